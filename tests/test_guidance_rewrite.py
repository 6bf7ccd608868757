"""Instruction rewriting (`rollout: {rewrite: [[pattern, replacement], ...]}`): the rules, their
errors, and a rewritten answer reaching the shipped Lift GUIDES policy's g in a real env."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from guides_pl.guidance.corrupt import CorruptedSource
from guides_pl.guidance.instructions import FixedSource
from guides_pl.guidance.oracle import ExpertOracle
from guides_pl.guidance.rewrite import RewrittenSource, compile_rules, rewrite_source

FILES = Path(__file__).resolve().parents[1] / "model_zoo" / "files"
NODIR = [[r", moving [a-z]+( and [a-z]+)*\.$", ", and."]]  # the stack Instructor's approach quirk


def test_rules_apply_in_order_and_are_counted() -> None:
    src = RewrittenSource(FixedSource("Approach the red cube with the gripper open, moving forward and right."), NODIR)
    src.reset()
    assert src({}, "stack") == "Approach the red cube with the gripper open, and."
    assert src.last_true.endswith("moving forward and right.")
    assert RewrittenSource(FixedSource("Lift the cube vertically."), NODIR)({}, "t") == "Lift the cube vertically."
    two = RewrittenSource(FixedSource("Grasp it."), [["Grasp", "Hold"], ["Hold it", "Hold the cube"]])
    assert two({}, "t") == "Hold the cube."  # the second rule sees the first one's output
    assert RewrittenSource(FixedSource("Grasp it."), {"Grasp": "Take"})({}, "t") == "Take it."
    stats = src.episode_stats()
    assert stats == {"rewritten_queries": 1.0, "rewritten_rate": 1.0}
    src({}, "stack")
    src.reset()
    assert src.episode_stats()["rewritten_queries"] == 0.0


def test_bad_rules_name_the_rule() -> None:
    with pytest.raises(ValueError, match=r"rule 1: invalid regex '\(unclosed'"):
        compile_rules([["a", "b"], ["(unclosed", "x"]])
    with pytest.raises(ValueError, match=r"rule 0: expected \[pattern, replacement\]"):
        compile_rules(["just a string"])
    with pytest.raises(ValueError, match=r"rule 0: expected"):
        compile_rules([["a", 1]])
    with pytest.raises(ValueError, match="no rules"):
        compile_rules([])
    assert rewrite_source(None, NODIR) is None
    inner = FixedSource("x.")
    assert rewrite_source(inner, None) is inner and rewrite_source(inner, []) is inner


def _rollout(options: dict, steps: int = 12, seed: int = 3) -> tuple[np.ndarray, list[str], dict]:
    from guides_pl.envs.factory import make_env
    from guides_pl.guidance.rollout_policy import from_spec

    torch.set_num_threads(1)
    policy = from_spec(str(FILES / "lift-bct-guides.ckpt"), gate="phi", tau_sim=0.95, **options)
    env = make_env(policy.model.metadata["env_args"], camera=list(policy.cameras), image_size=policy.image_size)
    try:
        policy.bind_env(env)
        torch.manual_seed(seed)
        obs = env.reset(seed=seed)
        policy.reset()
        actions, instructions = [], []
        for _ in range(steps):
            actions.append(np.asarray(policy(obs), dtype=np.float64))
            instructions.append(policy.instruction)
            obs, *_ = env.step(actions[-1])
        return np.stack(actions), instructions, policy.episode_stats()
    finally:
        env.close()


def test_a_rewritten_answer_reaches_the_policy() -> None:
    """The policy is guided by the rewritten text (its g, hence its actions, change), and the
    episode's stats count the rewrites."""
    said = "Approach the cube with the gripper open, moving left."
    plain_a, plain_i, _ = _rollout({"source": "fixed", "instruction": said})
    a, instr, stats = _rollout({"source": "fixed", "instruction": said, "rewrite": NODIR})
    assert set(plain_i) == {said} and set(instr) == {"Approach the cube with the gripper open, and."}
    assert stats["rewritten_rate"] == 1.0 and stats["rewritten_queries"] == stats["instructor_queries"] > 0
    assert not np.allclose(a, plain_a)
    # a rule that changes nothing leaves the rollout bit for bit as it was
    same_a, same_i, _ = _rollout({"source": "fixed", "instruction": said, "rewrite": [["^Grasp", "Hold"]]})
    assert same_i == plain_i and np.array_equal(same_a, plain_a)


def test_an_oracle_under_two_wrappers_still_observes_every_step() -> None:
    """The rollout policy finds the expert oracle under a rewrite of a corruption (it must see each
    observation to keep its grasp history); before, only one wrapper was looked through."""
    # (the policy built directly, with no shadow oracle: from_spec passes the source's oracle as one)
    from guides_pl.guidance.rollout_policy import from_spec

    policy = from_spec(str(FILES / "lift-bct-guides.ckpt"), source="expert_oracle", gate="phi", rewrite=NODIR)
    assert isinstance(policy.source, RewrittenSource) and isinstance(policy.source.inner, ExpertOracle)
    assert policy._oracles == [policy.source.inner]
    nested = RewrittenSource(CorruptedSource(policy.source.inner, 0.5, ["A.", "B."]), NODIR)
    policy2 = type(policy)(policy.model, nested, gate=policy.gate)
    assert policy2._oracles == [policy.source.inner]
