"""The experiment diagnostics (agreement recording, corruption, rewriting, a Reflector's arm) as
source wrappers built by `guides_pl.experiments.diagnostics.builder`: the same rollouts, bit for
bit, as when they were keyword arguments of the method's `from_spec`
(tests/golden/diagnostics_rollouts.json, written by the code before the move with
tests/golden/make_diagnostics_rollouts.py; its `random_shadow` case re-written since, when
`RandomSource` began drawing from the episode seed); and the method's own builder takes none of
them."""

from __future__ import annotations

import importlib.util
import json
import logging
from pathlib import Path

import pytest
import torch
from golden_match import assert_matches_golden, matches_golden

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"


def _maker():
    spec = importlib.util.spec_from_file_location("make_diagnostics_rollouts", GOLDEN_DIR / "make_diagnostics_rollouts.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# The Reflector arm's rollout policy lacked the guided policy's `start_episode` and
# `episode_steps` hooks when the golden file was written: no per-step agreement records, and its
# shadow oracle kept one expert style (its agreement statistics). Its actions and instructions
# are checked as they were; the records are checked to exist.
HOOKS_FIXED_SINCE = {"reflective_shadow"}


@pytest.mark.slow
def test_diagnostics_arms_act_as_before() -> None:
    """Every case of the golden file through the experiment entries: the same instructions,
    per-step agreement records and episode statistics (timings aside), their floats and the
    actions to float32 rounding (the file was written on another CPU: tests/golden_match.py)."""
    from guides_pl.experiments.diagnostics.entries import experiment_entry

    golden = json.loads((GOLDEN_DIR / "diagnostics_rollouts.json").read_text())
    now = _maker().run_all(experiment_entry)
    assert set(now) == set(golden)
    for name, want in golden.items():
        got = now[name]
        assert_matches_golden(torch.tensor(got["actions"]), torch.tensor(want["actions"]), f"{name}: actions")
        assert got["instructions"] == want["instructions"], name
        if name in HOOKS_FIXED_SINCE:  # the golden's Reflector arm lost its per-step records
            assert want["steps"] is None and got["steps"] is not None, name
            shadow = {"instruction_agreement", "instruction_agreement_exact", "oracle_recovered"}
            assert matches_golden({k: got["stats"].get(k) for k in set(want["stats"]) - shadow},
                                  {k: v for k, v in want["stats"].items() if k not in shadow}), name
            continue
        assert matches_golden(got["steps"], want["steps"]), name
        # every statistic as it was; a key added since to a part the move did not touch (the
        # Reflector's `reflector_changed`) may come on top
        assert matches_golden({k: got["stats"].get(k) for k in want["stats"]}, want["stats"]), name
        assert set(got["stats"]) - set(want["stats"]) <= {"reflector_changed"}, name


def test_the_method_takes_no_diagnostics() -> None:
    """`from_spec` of the guided policy has the method's knobs only; the experiment builders add
    the diagnostics, and an option of neither is refused by the relabel command's check."""
    import inspect

    from guides_pl.experiments.diagnostics import builder
    from guides_pl.experiments.diagnostics.entries import DIAGNOSTIC_OPTIONS
    from guides_pl.experiments.policy_options import check_entry, check_options
    from guides_pl.guidance import rollout_policy

    method = set(inspect.signature(rollout_policy.from_spec).parameters)
    assert not method & set(DIAGNOSTIC_OPTIONS)
    for fn in (builder.guided, builder.reflective):
        assert set(DIAGNOSTIC_OPTIONS) <= set(inspect.signature(fn).parameters)
    assert check_entry("guided") is builder.guided and check_entry("reflective") is builder.reflective
    check_options("guided", builder.guided, {"source": "expert_oracle", "corrupt_p": 0.25, "agreement_every": 3})
    with pytest.raises(ValueError, match="'corrupt_q'"):
        check_options("guided", builder.guided, {"corrupt_q": 0.25})
    with pytest.raises(ValueError, match="agreement_every must be >= 1"):
        builder.diagnostics("next_action", agreement_every=0)


def test_the_old_demo_oracle_name_is_an_alias_that_says_so(caplog: pytest.LogCaptureFixture) -> None:
    """"oracle" (the demo-label oracle) is now "demo_oracle"; the old name still builds it and logs
    one line naming the new one."""
    from guides_pl.guidance.rollout_policy import SOURCE_ALIASES, SOURCES, source_name

    assert "demo_oracle" in SOURCES and "oracle" not in SOURCES and SOURCE_ALIASES == {"oracle": "demo_oracle"}
    with caplog.at_level(logging.WARNING, logger="guides_pl.guidance.rollout_policy"):
        assert source_name("oracle") == "demo_oracle"
    [record] = caplog.records
    assert "'demo_oracle'" in record.getMessage() and "\n" not in record.getMessage()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="guides_pl.guidance.rollout_policy"):
        assert source_name("demo_oracle") == "demo_oracle" and source_name("expert_oracle") == "expert_oracle"
    assert not caplog.records
