"""Instruction rewriting (`rollout: {rewrite: [[pattern, replacement], ...]}`): the rules, their
errors, and a rewritten answer reaching the shipped Lift GUIDES policy's g in a real env."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from guides_pl.experiments.diagnostics.corrupt import CorruptedSource
from guides_pl.experiments.diagnostics.rewrite import RewrittenSource, compile_rules, rewrite_source
from guides_pl.guidance.instructions import FixedSource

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
    from guides_pl.experiments.diagnostics.builder import guided

    torch.set_num_threads(1)
    policy = guided(str(FILES / "lift-bct-guides.ckpt"), gate="phi", tau_sim=0.95, **options)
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
    """The expert oracle under a rewrite of a corruption still gets the rollout policy's per-step
    hooks (it must see each observation to keep its grasp history): the wrappers pass `observe`
    and `bind_env` through to the source under them."""
    from guides_pl.experiments.diagnostics.builder import guided
    from guides_pl.experiments.diagnostics.oracle_agreement import AgreementRecorder
    from guides_pl.guidance.oracle import LABEL_KEYS

    policy = guided(str(FILES / "lift-bct-guides.ckpt"), source="expert_oracle", gate="phi", rewrite=NODIR)
    # the expert-oracle source records its own agreement, outermost; the rewrite under it
    assert isinstance(policy.source, AgreementRecorder) and policy.source.own
    assert isinstance(policy.source.inner, RewrittenSource) and policy.source.oracle is policy.source.inner.inner
    oracle = policy.source.oracle
    nested = RewrittenSource(CorruptedSource(oracle, 0.5, ["A.", "B."]), NODIR)
    obs = {k: np.zeros(7 if k == "object" else 4 if k.endswith("quat") else 2 if k.endswith("qpos") else 3)
           for k in LABEL_KEYS}
    oracle.reset()
    for _ in range(3):
        nested.observe(obs)
    assert len(oracle.history) == 3
    sentinel = object()
    assert getattr(nested, "end_step", sentinel) is sentinel  # a hook no source under it has: none


# ------------------------------------------------------------------ issue 33.3: checked and bounded


@pytest.mark.parametrize("rule, says", [
    (["(a)", r"\2"], r"rule 1: replacement '\\\\2' refers to group 2, but the pattern has 1 group"),
    (["(?P<noun>cube)", r"\g<verb>"], r"refers to group 'verb', which the pattern does not name \(named groups: noun\)"),
    (["a", r"\q"], r"bad escape \\q"),
    (["a", "x\\"], "lone backslash"),
    (["a", r"\g<1"], "bad group reference"),
    (["(?=a)b", "x"], "not valid for RE2"),
    ([r"(a)\1", "x"], "not valid for RE2"),
])
def test_replacements_and_patterns_are_checked_when_compiled(rule, says, capfd) -> None:
    """Before, `\\2` or `\\g<verb>` compiled and raised IndexError at the first query."""
    with pytest.raises(ValueError, match=says) as err:
        compile_rules([["x", "y"], rule] if rule[0] == "(a)" else [rule], option="rollout.rewrite")
    assert "\n" not in str(err.value) and "rollout.rewrite rule" in str(err.value)
    assert capfd.readouterr().err == ""  # RE2's C++ logging is off: the error is the only word


def test_a_catastrophic_pattern_on_a_long_answer_returns_at_once() -> None:
    """`(a+)+$` backtracks exponentially in Python's re (32 characters took minutes); RE2 is linear."""
    import time

    src = RewrittenSource(FixedSource("a" * 40 + "!"), [[r"(a+)+$", "x"]])
    t0 = time.perf_counter()
    assert src({}, "t") == "a" * 40 + "!"
    long = RewrittenSource(FixedSource("a" * 4000 + "!"), [[r"(a+)+$", "x"], [r"(a|aa)+b", "y"]])
    assert long({}, "t") == "a" * 4000 + "!"
    assert time.perf_counter() - t0 < 2.0


def test_an_answer_over_the_cap_passes_through_and_is_counted() -> None:
    from guides_pl.experiments.diagnostics.rewrite import MAX_TEXT_CHARS

    src = RewrittenSource(FixedSource("Grasp " * MAX_TEXT_CHARS), [["Grasp", "Hold"]])
    src.reset()
    assert src({}, "t") == "Grasp " * MAX_TEXT_CHARS
    assert src.episode_stats() == {"rewritten_queries": 0.0, "rewritten_rate": 0.0, "rewrite_skipped_queries": 1.0}


def test_non_ascii_replacements_survive() -> None:
    """RE2's own `sub` runs the literal text through unicode_escape (é became Ã©); ours does not."""
    assert RewrittenSource(FixedSource("Grasp it."), [["(?P<v>Grasp)", r"→ \g<v> é\n"]])({}, "t") == "→ Grasp é\n it."


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_TEMPLATE_BITS = ["\\", "g", "<", ">", "0", "1", "2", "3", "7", "8", "9", "a", "n", "q", ".", "é", "verb", "x"]


@settings(max_examples=400, deadline=None)
@given(st.lists(st.sampled_from(_TEMPLATE_BITS), max_size=10).map("".join),
       st.text(alphabet="abx é\n", max_size=20))
def test_replacements_mean_what_they_mean_in_python_re(template: str, text: str) -> None:
    """Fuzz: every replacement Python's `re.sub` accepts gives its text here, every one it refuses is
    refused when compiled (one line), never at a query."""
    import re

    pattern = "(?P<verb>a)(b)?"
    try:
        want = re.sub(pattern, template, text)
    except (re.error, IndexError):
        with pytest.raises(ValueError) as err:
            compile_rules([[pattern, template]])
        assert "\n" not in str(err.value)
        return
    assert RewrittenSource(FixedSource(text), [[pattern, template]])({}, "t") == want
