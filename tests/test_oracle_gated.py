"""The expert oracle asked only when the gate asks (`oracle: {every_step: false}`), and the
agreement recorded every k-th step (`agreement_every`): the two knobs that make oracle arms
affordable in long experiments (each oracle answer costs `horizon` env steps of look-ahead)."""

from __future__ import annotations

import pytest

from guides_pl.envs.factory import default_env_args
from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
from guides_pl.evaluation.specs import PolicySpec
from guides_pl.experiments.diagnostics.entries import experiment_entry
from guides_pl.guidance.oracle import build_expert_oracle

#: the guided policy as an experiment builds it (its diagnostics: agreement recording, corruption)
GUIDED = experiment_entry("guided")


def _run(ckpt, options, horizon=6):
    config = RolloutConfig(n_episodes=1, horizon=horizon, seed=0, n_workers=0, terminate_on_success=False)
    return run_rollouts(PolicySpec(GUIDED, str(ckpt), options), default_env_args("Lift"), config).episodes[0]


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


def test_the_oracle_expert_has_the_demos_style_drawn_per_episode(tmp_path) -> None:
    """The reference oracle resumes an expert of the demos' style variety (recorded by `collect`),
    its style drawn from each episode's seed like a demo expert's; it used to be the nominal
    expert (variety 0) in every episode."""
    import numpy as np

    from guides_pl.envs.collect import collect
    from guides_pl.envs.experts.base import Style
    from guides_pl.envs.factory import make_env

    data = collect(task="Lift", n_episodes=1, out_path=tmp_path / "lift.hdf5", seed=0, variety=0.4, progress=False)
    assert build_expert_oracle(None, "next_action", str(data)).variety == pytest.approx(0.4)
    assert build_expert_oracle({"variety": 0.0}, "next_action", str(data)).variety == 0.0
    with pytest.raises(ValueError, match="variety"):
        build_expert_oracle({"variety": 2.0}, "next_action")
    oracle = build_expert_oracle(None, "next_action")  # no file: collect's default, 1.0
    assert oracle.variety == 1.0
    env = make_env(default_env_args("Lift"), camera=[])
    try:
        oracle.bind_env(env)
        futures = {}
        for seed in (11, 12, 11):
            obs = env.reset(seed=5)
            oracle.reset()
            oracle.start_episode(0, seed)
            oracle.observe(obs)
            futures.setdefault(seed, []).append(np.stack([o["robot0_eef_pos"] for o in oracle.lookahead()]))
            assert oracle.expert.style == Style.sample(np.random.default_rng([seed, 0x5EED]), 1.0)
        np.testing.assert_array_equal(futures[11][0], futures[11][1])  # one seed, one expert
        assert not np.allclose(futures[11][0], futures[12][0])  # episodes differ as demos do
    finally:
        env.close()
