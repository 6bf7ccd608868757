"""`guides-pl upgrade` (issue 31, item 1): a robomimic-written checkpoint and dataset to a
before / after table in one command; a rerun resumes; bad inputs are one line, exit 2, before any
work. The checkpoint is written by robomimic 0.3's own training code (tests/test_robomimic_import.py:
config_factory → algo_factory → run_epoch → save_model) with a non-default epoch of 2 steps, and
the dataset gets its train / valid filter keys from robomimic's `split_train_val_from_hdf5`."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import h5py
import pytest
import torch
import yaml
from test_robomimic_import import robomimic_train

from guides_pl import cli


def _two_step_epochs(config) -> None:
    config.experiment.epoch_every_n_steps = 2


@pytest.fixture(scope="module")
def robomimic_files(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(robomimic `model_epoch_5.pth`: E = 5 epochs of 2 steps, its robomimic-split dataset)."""
    from robomimic.scripts.split_train_val import split_train_val_from_hdf5

    root = tmp_path_factory.mktemp("upgrade_inputs")
    data = root / "lift.hdf5"
    shutil.copy(lift_hdf5, data)
    split_train_val_from_hdf5(str(data), val_ratio=0.25)
    ckpt = robomimic_train(data, root / "model_epoch_5.pth", steps=2, configure=_two_step_epochs)
    return ckpt, data


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _upgrade(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    rc = cli.main(["upgrade", *argv])
    return rc, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


# ------------------------------------------------------------------------------- bad inputs (fast)
def _data_without_object(data: Path, tmp: Path) -> Path:
    out = tmp / "no_object.hdf5"
    shutil.copy(data, out)
    with h5py.File(out, "a") as f:
        del f["data/demo_1/obs/object"]
    return out


def _not_a_checkpoint(tmp: Path) -> Path:
    out = tmp / "model_epoch_3.pth"
    out.write_bytes(b"these bytes are not a torch checkpoint")
    return out


def _without_env_metadata(ckpt: Path, tmp: Path) -> Path:
    stored = torch.load(ckpt, weights_only=True, map_location="cpu")
    del stored["env_metadata"]
    out = tmp / ckpt.name
    torch.save(stored, out)
    return out


@pytest.mark.parametrize("case", ["missing_data_key", "not_a_checkpoint", "no_env_metadata", "both_sources",
                                  "no_source", "not_an_instructor", "no_states_to_render"])
def test_a_bad_input_is_one_line_and_exit_2_before_any_work(case: str, robomimic_files: tuple[Path, Path],
                                                            tmp_path: Path, capsys) -> None:
    ckpt, data = robomimic_files
    out = tmp_path / "out"
    source = ["--labels"]
    expect: list[str]
    if case == "missing_data_key":
        data = _data_without_object(data, tmp_path)
        expect = [str(data), "demo_1", "object"]
    elif case == "not_a_checkpoint":
        ckpt = _not_a_checkpoint(tmp_path)
        expect = [str(ckpt)]
    elif case == "no_env_metadata":  # nothing to roll out in
        ckpt = _without_env_metadata(ckpt, tmp_path)
        expect = [str(ckpt), "env_metadata"]
    elif case == "both_sources":
        source = ["--labels", "--instructor", "zoo:lift-instructor-tiny"]
        expect = ["--instructor", "--labels"]
    elif case == "no_source":
        source = []
        expect = ["--instructor", "--labels", "required"]
    elif case == "not_an_instructor":
        source = ["--instructor", str(tmp_path)]  # a folder, but no saved Instructor in it
        expect = [str(tmp_path), "guides_pl_instructor.json"]
    else:  # --labels on a file without camera images or the states to render them from
        data = tmp_path / "no_states.hdf5"
        shutil.copy(robomimic_files[1], data)
        with h5py.File(data, "a") as f:
            del f["data/demo_0/states"]
        expect = [str(data), "demo_0", "states", "agentview_image"]
    before = _sha(data) if data.is_file() else None
    rc, err = _upgrade(["--base-ckpt", str(ckpt), "--data", str(data), *source, "--out", str(out)], capsys)
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("guides-pl upgrade: error: ") and "Traceback" not in err[0]
    for part in expect:
        assert part in err[0], (part, err[0])
    assert not out.exists()  # nothing was written
    assert before is None or _sha(data) == before


def test_an_out_folder_made_from_another_data_file_is_refused(robomimic_files: tuple[Path, Path], tmp_path: Path,
                                                             capsys) -> None:
    """Its Instructor and arms were made from that file's copy: a rerun on this one would reuse them."""
    from guides_pl.upgrade import copy_data

    ckpt, data = robomimic_files
    other = tmp_path / "other" / data.name
    other.parent.mkdir()
    shutil.copy(data, other)
    out = tmp_path / "out"
    assert copy_data(other, out / "data" / other.name)
    listing = sorted(p.name for p in out.rglob("*"))
    rc, err = _upgrade(["--base-ckpt", str(ckpt), "--data", str(data), "--labels", "--out", str(out)], capsys)
    assert rc == 2 and len(err) == 1, err
    assert str(out) in err[0] and str(other) in err[0] and "another --out" in err[0]
    assert sorted(p.name for p in out.rglob("*")) == listing
    # the same file again is the resume case, not an error
    from guides_pl.upgrade import build_parser, check_inputs

    args = build_parser().parse_args(["--base-ckpt", str(ckpt), "--data", str(other), "--labels", "--out", str(out)])
    assert check_inputs(args).epochs == 5


def test_the_experiment_is_the_headline_recipe_for_a_tenth_of_the_bases_epochs(robomimic_files: tuple[Path, Path],
                                                                               tmp_path: Path) -> None:
    """The generated YAML parses as an experiment: base / control / GUIDES, GUIDES at the shipped
    recipe, +10% of the base's epochs without the min_epochs clamp, the base's own windows."""
    from guides_pl.experiments.experiment_config import load_experiment
    from guides_pl.quickstart import CONFIGS, RECIPE_KEYS
    from guides_pl.upgrade import build_parser, check_inputs, experiment_config

    ckpt, data = robomimic_files
    args = build_parser().parse_args(["--base-ckpt", str(ckpt), "--data", str(data), "--labels", "--out", str(tmp_path)])
    plan = check_inputs(args)
    assert (plan.epochs, plan.epoch_steps, plan.frame_stack) == (5, 2, 4)  # robomimic's own settings
    path = tmp_path / "experiment.yaml"
    path.write_text(yaml.safe_dump(experiment_config(args, plan, data, str(tmp_path / "instructor"), tmp_path)))
    cfg = load_experiment([path])
    assert [a.name for a in cfg.arms] == ["base", "control", "guides"]
    recipe = yaml.safe_load((CONFIGS / "guidance" / "guides_bc_transformer_cpu.yaml").read_text())["model"]["init_args"]
    guides = next(a for a in cfg.arms if a.name == "guides")
    assert {k: guides.finetune[k] for k in RECIPE_KEYS} == {k: recipe[k] for k in RECIPE_KEYS}
    control = next(a for a in cfg.arms if a.name == "control")
    assert control.guidance == "none" and control.finetune == {"trainable": "all", "optimizer": "base"}
    assert cfg.finetune["schedule_fraction"] == 0.1 and cfg.finetune["min_epochs"] == 1
    assert cfg.finetune["epoch_every_n_steps"] == "base"
    init = cfg.data["init_args"]
    stored = torch.load(ckpt, weights_only=True, map_location="cpu")
    assert sorted(init["obs_keys"]) == sorted(stored["shape_metadata"]["all_obs_keys"]) and init["frame_stack"] == 4
    assert cfg.rollout["seed"] == 7000 and cfg.rollout_policy["instructor"]["checkpoint"] == str(tmp_path / "instructor")


def test_a_zoo_instructor_is_the_rollouts_instructor(robomimic_files: tuple[Path, Path], tmp_path: Path) -> None:
    from guides_pl.upgrade import build_parser, check_inputs, experiment_config

    ckpt, data = robomimic_files
    args = build_parser().parse_args(["--base-ckpt", str(ckpt), "--data", str(data), "--instructor",
                                      "zoo:lift-instructor-tiny", "--out", str(tmp_path / "out")])
    plan = check_inputs(args)
    assert plan.instructor == "zoo:lift-instructor-tiny"
    cfg = experiment_config(args, plan, data, plan.instructor, tmp_path / "out")
    assert cfg["rollout_policy"]["instructor"] == {"checkpoint": "zoo:lift-instructor-tiny", "camera": "agentview"}


# ------------------------------------------------------------------------------ end to end (slow)
def _commands(printed: str) -> list[str]:
    return [ln.split()[2] for ln in printed.splitlines() if ln.startswith("$ guides-pl ")]


@pytest.mark.slow
def test_upgrade_a_robomimic_policy_in_one_command_then_resume(robomimic_files: tuple[Path, Path], tmp_path: Path,
                                                               capfd) -> None:
    ckpt, data = robomimic_files
    before = _sha(data)
    out = tmp_path / "up"
    argv = ["upgrade", "--base-ckpt", str(ckpt), "--data", str(data), "--labels", "--out", str(out),
            "--episodes", "2", "--horizon", "15", "--workers", "1", "--instructor-epochs", "1", "--batch-size", "8"]
    assert cli.main(argv) == 0
    printed = capfd.readouterr().out
    assert _commands(printed) == ["label", "render", "fit", "experiment"], printed[-3000:]
    assert "--directions" in printed  # the file has the object's pose
    assert "| guides |" in printed and "| base |" in printed  # the table
    assert _sha(data) == before  # the user's file is never modified
    res = out / "experiments" / "upgrade"
    assert (res / "results.png").stat().st_size > 0
    report = json.loads((res / "results.json").read_text())
    assert [r["arm"] for r in report["rows"]] == ["base", "control", "guides"]
    episodes = [sorted(r["outcomes"]["0"]) for r in report["rows"]]
    assert episodes == [["7000", "7001"]] * 3  # the same episode seeds for every arm
    for arm in ("control", "guides"):
        train = json.loads((res / arm / "seed_0" / "train.json").read_text())
        assert train["schedule"]["epochs"] == 1 and train["schedule"]["base_epochs"] == 5  # ceil(10% of 5)
        final = torch.load(res / arm / "seed_0" / "final.ckpt", weights_only=True, map_location="cpu")
        assert final["global_step"] == 2  # one epoch of the robomimic run's 2 steps
    with h5py.File(out / "data" / "lift.hdf5", "r") as f:
        demo = f["data/demo_0"]
        assert "instructions" in demo and demo["obs/agentview_image"].shape[1:] == (32, 32, 3)

    # a second run: nothing relabelled, rendered or retrained; the cached rollouts are the table
    finals = {p: p.stat().st_mtime_ns for p in res.rglob("final.ckpt")}
    instructor = out / "instructor" / "guides_pl_instructor.json"
    stamp = instructor.stat().st_mtime_ns
    assert cli.main(argv) == 0
    again_printed = capfd.readouterr().out
    assert _commands(again_printed) == ["experiment"]
    assert {p: p.stat().st_mtime_ns for p in res.rglob("final.ckpt")} == finals and len(finals) == 2
    assert instructor.stat().st_mtime_ns == stamp
    again = json.loads((res / "results.json").read_text())
    assert [r["outcomes"] for r in again["rows"]] == [r["outcomes"] for r in report["rows"]]
