"""`guides-pl evaluate` checks its inputs before the first rollout (issues 31 item 4, 33 items 5-6)
and puts base and GUIDES checkpoints in one table (issue 31 item 5).

Each bad input ends in one line and exit 2 with nothing written: a GUIDES checkpoint without an
instruction source, an unknown env name, malformed `--env-args`, a robomimic `.pth` without
`env_metadata`, a gate that can only ask once per episode. An episode that cannot run for a
configuration reason stops the command before the next one; a gate that never reopened in a long
episode does too, unless `--allow-sparse-queries`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from guides_pl.cli import main


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _run(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(["evaluate", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_line(err: str, *needles: str) -> str:
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err[-3000:]
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


FAST = ("--episodes", "1", "--workers", "0", "--horizon", "5", "--out", "out", "--quiet")


def test_a_guides_checkpoint_without_a_source_is_refused_before_rollout(in_tmp, capsys, tiny_guides_ckpt) -> None:
    ckpt, labeled = tiny_guides_ckpt
    rc, out, err = _run(capsys, "--ckpt", str(ckpt), *FAST)
    assert rc == 2 and out == ""
    _one_line(err, str(ckpt), "needs an instruction source", "--instructor")
    assert "episode" not in err and not (in_tmp / "out").exists()
    rc, _, err = _run(capsys, "--ckpt", str(ckpt), "--guidance", "oracle", *FAST)
    assert rc == 2
    _one_line(err, "--guidance oracle needs --labels")
    rc, _, err = _run(capsys, "--ckpt", str(ckpt), "--guidance", "fixed", *FAST)
    assert rc == 2
    _one_line(err, "--guidance fixed needs --instruction")
    rc, _, err = _run(capsys, "--ckpt", str(ckpt), "--instructor", str(in_tmp / "nope"), *FAST)
    assert rc == 2
    _one_line(err, f"{in_tmp / 'nope'}: no such file")
    assert not (in_tmp / "out").exists()


def test_a_control_checkpoint_needs_no_instruction_source(in_tmp, capsys, tiny_guides_ckpt) -> None:
    """A control arm's checkpoint (GuidanceFinetune, guidance none) has no ψ_η: evaluating it
    asked for an Instructor (the zoo's control card command failed that way)."""
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.guidance.finetune import GuidanceFinetune

    guides, labeled = tiny_guides_ckpt
    control = GuidanceFinetune(str(guides.parent / "base.ckpt"), guidance="none", schedule_override=1, eta_budget=None)
    t = pl.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                   enable_model_summary=False, default_root_dir=str(in_tmp), max_steps=2)
    t.fit(control, RobomimicDataModule(str(labeled), frame_stack=4, batch_size=16, train_filter_key=None,
                                       valid_filter_key=None))
    t.save_checkpoint(str(in_tmp / "control.ckpt"))
    rc, out, err = _run(capsys, "--ckpt", str(in_tmp / "control.ckpt"), *FAST)
    assert rc == 0, err[-2000:]
    assert json.loads((in_tmp / "out" / "result.json").read_text())
    # a GUIDES checkpoint in the same command still needs its source
    rc, _, err = _run(capsys, "--ckpt", str(in_tmp / "control.ckpt"), str(guides), *FAST)
    assert rc == 2
    _one_line(err, str(guides), "needs an instruction source")


def test_env_inputs_are_checked_before_rollout(in_tmp, capsys, tiny_base_ckpt) -> None:
    rc, out, err = _run(capsys, "--ckpt", str(tiny_base_ckpt), "--env-name", "NoSuchEnv", *FAST)
    assert rc == 2 and out == ""
    _one_line(err, "--env-name NoSuchEnv", "unknown robosuite environment 'NoSuchEnv'")
    assert "episode" not in err
    rc, _, err = _run(capsys, "--ckpt", str(tiny_base_ckpt), "--env-args", "{bad", *FAST)
    assert rc == 2
    _one_line(err, "--env-args: not valid JSON")
    rc, _, err = _run(capsys, "--ckpt", str(tiny_base_ckpt), "--env-args", "[1, 2]", *FAST)
    assert rc == 2
    _one_line(err, "--env-args: expected a JSON object with an 'env_name'")
    for entry, says in (("os:system", "use one of checkpoint"), ("guides_pl.nope:f", "No module named"),
                        ("guides_pl.evaluation.specs:POLICY_ENTRIES", "is not a function")):
        rc, _, err = _run(capsys, "--ckpt", str(tiny_base_ckpt), "--policy-entry", entry, *FAST)
        assert rc == 2
        _one_line(err, f"--policy-entry {entry!r}", says)
    for flag, value in (("--video-size", "100000"), ("--workers", "-1"), ("--timeout", "0"), ("--videos", "-2")):
        rc, _, err = _run(capsys, "--ckpt", str(tiny_base_ckpt), *FAST, flag, value)
        assert rc == 2
        _one_line(err, f"{flag} {value}", "must be >=")
    assert not (in_tmp / "out").exists()


def test_a_robomimic_checkpoint_without_env_metadata_is_one_line(in_tmp, capsys, lift_hdf5) -> None:
    from test_robomimic_import import robomimic_train

    pth = robomimic_train(lift_hdf5, in_tmp / "model_epoch_3.pth", steps=1)
    ckpt = torch.load(pth, map_location="cpu", weights_only=False)
    del ckpt["env_metadata"]
    torch.save(ckpt, pth)
    capsys.readouterr()  # robomimic's training chatter
    rc, out, err = _run(capsys, "--ckpt", str(pth), *FAST)
    assert rc == 2 and out == ""
    _one_line(err, str(pth), "env_metadata", "--dataset")
    assert not (in_tmp / "out").exists()
    # given the dataset it was trained on, it runs
    rc, out, _ = _run(capsys, "--ckpt", str(pth), "--dataset", str(lift_hdf5), *FAST)
    assert rc == 0 and "Lift" in out


def test_an_episode_with_a_configuration_error_stops_the_command(in_tmp, capsys, tiny_guides_ckpt) -> None:
    ckpt, _ = tiny_guides_ckpt
    broken = in_tmp / "instructor"  # exists, but holds no Instructor: only building the policy finds out
    broken.mkdir()
    rc, out, err = _run(capsys, "--ckpt", str(ckpt), "--instructor", str(broken), "--episodes", "3",
                        "--workers", "0", "--horizon", "5", "--out", "out")
    assert rc == 2 and out == ""
    _one_line(err, "episode 0 (seed 0) could not run: policy_error", "stopped before the next episode")
    assert "episode 2/3" not in err and not (in_tmp / "out" / "result.json").exists()


def test_a_gate_that_cannot_reopen_is_refused_unless_asked_for(in_tmp, capsys, tiny_guides_ckpt) -> None:
    ckpt, labeled = tiny_guides_ckpt
    oracle = ("--ckpt", str(ckpt), "--guidance", "oracle", "--labels", str(labeled), "--gate", "phi")
    # known before rollout: no cosine similarity is below -1
    rc, _, err = _run(capsys, *oracle, "--tau-sim", "-1", *FAST)
    assert rc == 2
    _one_line(err, "--tau-sim -1.0", "once per episode", "--allow-sparse-queries")
    rc, _, err = _run(capsys, *oracle, "--tau-sim", "1.5", *FAST)
    assert rc == 2
    _one_line(err, "--tau-sim 1.5", "[-1, 1]")


@pytest.mark.slow
def test_a_gate_that_never_reopened_stops_after_one_episode(in_tmp, capsys, tiny_guides_ckpt) -> None:
    ckpt, labeled = tiny_guides_ckpt
    oracle = ("--ckpt", str(ckpt), "--guidance", "oracle", "--labels", str(labeled), "--gate", "phi")
    # known after one episode: a threshold consecutive frames never reach; stops before episode 2
    long = ("--episodes", "3", "--workers", "0", "--horizon", "25", "--out", "out")
    rc, out, err = _run(capsys, *oracle, "--tau-sim", "-0.9999", *long)
    assert rc == 2 and out == ""
    _one_line(err, "episode 0 (seed 0) asked the instruction source 1 time in 25 planning steps",
              "query rate 0.040", "--gate-reference last_query", "--allow-sparse-queries")
    assert "episode 1/3" in err and "episode 2/3" not in err and not (in_tmp / "out").exists()
    rc, out, err = _run(capsys, *oracle, "--tau-sim", "-0.9999", "--allow-sparse-queries", *long)
    assert rc == 0 and "Lift" in out, err[-2000:]


@pytest.mark.slow
def test_base_and_guides_checkpoints_in_one_table(in_tmp, capsys, tiny_guides_ckpt) -> None:
    ckpt, labeled = tiny_guides_ckpt
    base = ckpt.with_name("base.ckpt")
    fixed = in_tmp / "fixed.yaml"
    fixed.write_text(yaml.safe_dump({"source": "fixed", "instruction": "lift the cube", "tau_sim": 1.0}))
    rc, out, err = _run(capsys, "--ckpt", str(base), str(ckpt), "--ckpt", f"{ckpt}::{fixed}",
                        "--guidance", "oracle", "--labels", str(labeled), "--name", "base", "oracle", "fixed",
                        "--episodes", "1", "--workers", "0", "--horizon", "5", "--out", "out", "--quiet")
    assert rc == 0, err[-2000:]
    assert [ln.split()[0] for ln in out.splitlines()[2:5]] == ["base", "oracle", "fixed"]
    runs = json.loads((in_tmp / "out" / "result.json").read_text())["runs"]
    policies = [(r["policy"]["entry"], r["policy"]["options"].get("source"), r["policy"]["options"].get("instruction"))
                for r in runs]
    assert policies == [("checkpoint", None, None), ("guided", "oracle", None), ("guided", "fixed", "lift the cube")]
    assert runs[2]["policy"]["options"]["tau_sim"] == 1.0 and "tau_sim" not in runs[1]["policy"]["options"]


def test_per_checkpoint_options_are_checked_before_rollout(in_tmp, capsys, tiny_guides_ckpt) -> None:
    ckpt, labeled = tiny_guides_ckpt
    base = ckpt.with_name("base.ckpt")
    fixed = in_tmp / "fixed.yaml"
    fixed.write_text(yaml.safe_dump({"source": "fixed", "instruction": "lift the cube"}))
    # an options file holds the guided builder's options, and only for a GUIDES checkpoint
    bad = in_tmp / "bad.yaml"
    bad.write_text(yaml.safe_dump({"tau": 0.9, "source": "fixed", "instruction": "x"}))
    rc, _, err = _run(capsys, "--ckpt", f"{ckpt}::{bad}", *FAST)
    assert rc == 2
    _one_line(err, "takes no option(s) ['tau']", f"(in {bad})")
    bad.write_text(yaml.safe_dump({"source": "telepathy"}))
    rc, _, err = _run(capsys, "--ckpt", f"{ckpt}::{bad}", *FAST)
    assert rc == 2
    _one_line(err, "field source: 'telepathy' is not one of", f"(in {bad})")
    rc, _, err = _run(capsys, "--ckpt", f"{base}::{fixed}", *FAST)
    assert rc == 2
    _one_line(err, "guidance options for a base checkpoint")
    # guidance options with base checkpoints only stay a usage error
    rc, _, err = _run(capsys, "--ckpt", str(base), "--guidance", "oracle", *FAST)
    assert rc == 2
    _one_line(err, "need a GUIDES checkpoint")
    # the base row does not take the command line's guidance options: mixing passes the checks
    # (the refusal below comes from the GUIDES row's own options, after the base row was accepted)
    sparse = in_tmp / "sparse.yaml"
    sparse.write_text(yaml.safe_dump({"source": "oracle", "dataset": [str(labeled)], "tau_sim": -1}))
    rc, _, err = _run(capsys, "--ckpt", str(base), f"{ckpt}::{sparse}", "--tau-sim", "0.9", *FAST)
    assert rc == 2
    _one_line(err, f"--tau-sim -1.0 (in {sparse})", "once per episode")
    assert not (in_tmp / "out").exists()


def _guidance_values():
    from hypothesis import strategies as st

    scalar = st.none() | st.booleans() | st.integers(-3, 3) | st.floats(allow_nan=True) | st.text(max_size=8)
    return scalar | st.lists(scalar, max_size=3) | st.dictionaries(st.text(max_size=4), scalar, max_size=2)


def test_any_options_file_is_read_or_refused_in_one_line(tmp_path_factory) -> None:
    """Fuzz: a `PATH::OPTIONS.yaml` mapping of any keys and values either applies typed options or
    raises EvaluateError (one line), never another exception."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from guides_pl.evaluation.evaluate_checks import FILE_KEYS, EvaluateError, check_guided, row_args
    from guides_pl.evaluation.evaluate_cli import build_parser

    base = build_parser().parse_args(["--ckpt", "x.ckpt"])
    folder = tmp_path_factory.mktemp("options")

    keys = st.sampled_from([*FILE_KEYS, "instructor", "seed", "oracle"]) | st.text(max_size=5)

    @settings(max_examples=150, deadline=None)
    @given(st.dictionaries(keys, _guidance_values(), max_size=4))
    def check(doc: dict) -> None:
        path = folder / "opts.yaml"
        path.write_text(yaml.safe_dump(doc))
        try:
            args = row_args(base, str(path))
            check_guided(args, "x.ckpt", f" (in {path})")
        except EvaluateError as err:
            assert "\n" not in str(err).strip()
            return
        assert args.tau_sim is None or isinstance(args.tau_sim, float)
        assert args.guidance is None or isinstance(args.guidance, str)  # its name: checked against the builder's
        assert isinstance(args.allow_sparse_queries, bool)

    check()


def test_an_options_file_is_in_the_format_the_other_commands_read() -> None:
    """The shipped rollout options of the can headline (`relabel-rollouts --options`) read as one
    checkpoint's options: the command line's names where it has them, the rest for the builder."""
    from guides_pl.evaluation.evaluate_checks import row_args
    from guides_pl.evaluation.evaluate_cli import build_parser

    shipped = Path(__file__).resolve().parents[1] / "configs/rollout/headline_can_instructor.yaml"
    args = row_args(build_parser().parse_args(["--ckpt", "x.ckpt", "--tau-sim", "0.5"]), str(shipped))
    assert (args.guidance, args.instructor, args.instructor_camera, args.labels, args.tau_sim, args.gate_reference) \
        == ("instructor", "runs/instructor/tiny_headline", "agentview", ["data/cann80_img.hdf5"], 0.95, "last_query")
    assert args.extra_options == {"oracle": {"every_step": False, "check_restore": False}, "image_size": 32}
