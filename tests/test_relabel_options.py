"""`guides-pl relabel-rollouts --entry/--options` checked before anything runs (issue 33.6): an
unknown key, a wrong type, a rewrite rule that cannot run, a builder outside guides_pl are one line
naming the option and exit 2; a hostile `--entry os:system` is never called."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from guides_pl.cli import main as cli_main
from guides_pl.experiments.policy_options import check_entry, check_options


@pytest.fixture
def fake_ckpt(tmp_path):
    path = tmp_path / "policy.ckpt"
    path.write_bytes(b"never read: the options are refused first")
    return path


def _run(capsys, ckpt, tmp_path, *extra: str) -> tuple[int, list[str]]:
    rc = cli_main(["relabel-rollouts", "--ckpt", str(ckpt), "--out", str(tmp_path / "out.hdf5"), "--quiet", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


@pytest.mark.parametrize("entry, options, says", [
    ("guided", {"bogus": 1}, "'bogus': not an option of the 'guided' builder"),
    ("guided", {"tau_sim": "high"}, 'tau_sim'),
    ("guided", {"rewrite": [["(a)", "\\2"]]}, "rewrite rule 0: replacement '\\\\2' refers to group 2"),
    ("guided", {"rewrite": [["(?P<n>a)", "\\g<verb>"]]}, "refers to group 'verb'"),
    ("guided", {"rewrite": "x"}, "rewrite"),
    ("checkpoint", {"source": "oracle"}, "'source': not an option of the 'checkpoint' builder"),
    ("reflective", {"nope": 1}, "'nope': not an option of the 'reflective' builder"),
])
def test_bad_options_are_one_line_and_exit_2(capsys, fake_ckpt, tmp_path, entry, options, says):
    rc, err = _run(capsys, fake_ckpt, tmp_path, "--entry", entry, "--options", json.dumps(options))
    assert rc == 2 and len(err) == 1 and "--options" in err[0] and says in err[0], err
    assert not (tmp_path / "out.hdf5").exists()


@pytest.mark.parametrize("entry", ["os:system", "subprocess:call", "builtins:exec", "nosuchthing"])
def test_an_entry_outside_guides_pl_is_refused_unimported(capsys, fake_ckpt, tmp_path, entry):
    rc, err = _run(capsys, fake_ckpt, tmp_path, "--entry", entry)
    assert rc == 2 and len(err) == 1 and f"--entry {entry!r}: not a policy builder" in err[0]


def test_a_yaml_options_file_is_named(capsys, fake_ckpt, tmp_path):
    opts = tmp_path / "guided.yaml"
    opts.write_text("source: oracle\nsourse: instructor\n")
    rc, err = _run(capsys, fake_ckpt, tmp_path, "--entry", "guided", "--options", str(opts))
    assert rc == 2 and len(err) == 1 and str(opts) in err[0] and "'sourse'" in err[0]


def test_good_options_pass():
    from guides_pl.experiments.diagnostics.builder import guided

    check_options("guided", guided, {"source": "demo_oracle", "tau_sim": 0.9, "rewrite": [["a", "b"]],
                                     "instructor": {"zero_shot": True}})
    assert check_entry("guided") is guided  # an experiment's rollout_policy mapping, diagnostics included


_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
                       lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=5), kids, max_size=3),
                       max_leaves=6)
_keys = st.sampled_from(["source", "tau_sim", "rewrite", "instructor", "corrupt_p", "seed", "gate", "oracle",
                         "image_size", "bogus", ""]) | st.text(max_size=6)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.dictionaries(_keys, _values, max_size=4))
def test_fuzz_options_pass_or_raise_one_line(options):
    """Fuzz: any JSON options pass the check or raise one ValueError line naming --options."""
    from guides_pl.experiments.diagnostics.builder import guided

    try:
        check_options("guided", guided, options)
    except ValueError as err:
        assert "\n" not in str(err) and str(err).startswith("--options"), str(err)


@pytest.mark.parametrize("args, says", [
    (["--episodes", "0"], "--episodes 0: must be >= 1"),
    (["--horizon", "0"], "--horizon 0: must be >= 1"),
    (["--image-size", "100000"], "--image-size 100000: must be between"),
    (["--workers", "0"], "--workers 0: must be >= 1"),
    (["--window", "0"], "--window 0"),
    (["--valid-fraction", "2"], "--valid-fraction 2.0"),
])
def test_out_of_range_numbers_are_refused_first(capsys, fake_ckpt, tmp_path, args, says):
    rc, err = _run(capsys, fake_ckpt, tmp_path, *args)
    assert rc == 2 and len(err) == 1 and says in err[0], err
    assert not (tmp_path / "out.hdf5").exists()
