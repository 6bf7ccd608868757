"""The expert oracle asked only when the gate asks (`oracle: {every_step: false}`), and the
agreement recorded every k-th step (`agreement_every`): the two knobs that make oracle arms
affordable in long experiments (each oracle answer costs `horizon` env steps of look-ahead)."""

from __future__ import annotations

import pytest

from guides_pl.envs.factory import default_env_args
from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
from guides_pl.evaluation.specs import PolicySpec
from guides_pl.guidance.oracle import build_expert_oracle


def _run(ckpt, options, horizon=6):
    config = RolloutConfig(n_episodes=1, horizon=horizon, seed=0, n_workers=0, terminate_on_success=False)
    return run_rollouts(PolicySpec("guided", str(ckpt), options), default_env_args("Lift"), config).episodes[0]


def test_gated_oracle_is_asked_only_when_the_gate_opens(tiny_guides_ckpt) -> None:
    ckpt, data = tiny_guides_ckpt
    every = _run(ckpt, {"source": "expert_oracle", "tau_sim": -1.0})
    gated = _run(ckpt, {"source": "expert_oracle", "tau_sim": -1.0, "oracle": {"every_step": False},
                        "agreement_every": 3})
    # tau_sim = -1: the gate never opens after the first step, so only the first step is a query
    assert every.guidance["source_calls"] == every.length == 6
    assert gated.guidance["source_calls"] == gated.guidance["instructor_queries"] == 1
    assert gated.steps["t"] == [0, 3] and len(gated.steps["agree"]) == 2
    assert gated.steps["agree"][0] is True  # step 0: the instruction is the oracle's own answer
    assert set(gated.steps["instruction"]) == {gated.steps["instruction"][0]}  # held between queries
    assert every.steps["t"] == list(range(6))


def test_oracle_options_are_checked() -> None:
    assert build_expert_oracle({"every_step": False}, "next_action").every_step is False
    assert build_expert_oracle(None, "next_action").every_step is True
    with pytest.raises(ValueError, match="every_step"):
        build_expert_oracle({"every_steps": False}, "next_action")
