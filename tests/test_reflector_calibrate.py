"""Calibrating the Reflector's τ on a real tiny Instructor over held-out labeled Lift frames, and the
experiment report's trigger rate / execution-log size for a Reflector arm rolled out for real."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from guides_pl.reflector.calibrate import calibrate_tau, confidence_auroc, tau_for_rate


@pytest.fixture(scope="module")
def labeled_and_instructor(lift_hdf5_images: Path, tmp_path_factory: pytest.TempPathFactory,
                           fit_tiny_instructor) -> tuple[Path, Path]:
    """(a labeled copy of the 2-demo image file, a tiny Instructor saved after training on the
    first demo's frames: the second demo is the held-out split the calibration reads)."""
    import torch

    from guides_pl.instructor.dataset import InstructionDataset, split_demos
    from guides_pl.instructor.label_cli import main as label_main
    from guides_pl.instructor.prompt import build_messages

    root = tmp_path_factory.mktemp("calibrate")
    labeled = root / "lift_img_labeled.hdf5"
    shutil.copy(lift_hdf5_images, labeled)
    assert label_main(["--data", str(labeled)]) == 0
    train, valid = split_demos(labeled)
    assert train and valid
    samples = InstructionDataset(labeled, train, stride=4).samples
    torch.manual_seed(0)
    inst = fit_tiny_instructor(sorted({s["answer"] for s in samples}), [build_messages(s["task"], s["state"]) for s in samples],
                               [s["image"] for s in samples], [s["answer"] for s in samples], target_loss=0.3)
    inst.save_pretrained(root / "instructor")
    return labeled, root / "instructor"


def test_tau_for_rate_counts_nan_as_firing_and_caps_at_one() -> None:
    conf = np.array([0.2, np.nan, 0.5, 0.9, 0.7])
    assert tau_for_rate(conf, 0.0) == 0.2  # nothing with a number lies below the smallest
    assert tau_for_rate(conf, 0.2) == 0.2  # the NaN alone is 1 of 5
    assert tau_for_rate(conf, 0.4) == 0.5  # NaN and 0.2
    assert 0.9 < tau_for_rate(conf, 1.0) <= 1.0
    assert confidence_auroc(np.array([0.9, 0.8, 0.1]), np.array([True, True, False])) == 1.0
    res = calibrate_tau({"confidence": conf, "correct": np.array([False, False, True, True, True]),
                         "parsed": np.array([True, False, True, True, True])}, rates=[0.4], taus=[0.95])
    (at40, at95) = res["thresholds"]
    assert (at40["rate"], at40["accuracy_fired"], at40["accuracy_kept"]) == (0.4, 0.0, 1.0)
    assert at95["target_rate"] is None and at95["rate"] == 1.0 and at95["accuracy_kept"] is None
    with pytest.raises(ValueError, match="trigger rate"):
        tau_for_rate(conf, 1.5)


def test_calibrate_cli_taus_reproduce_the_rates_through_the_reflector(labeled_and_instructor, tmp_path: Path,
                                                                      capsys) -> None:
    from guides_pl.cli import main as cli
    from guides_pl.instructor.inference import Instructor
    from guides_pl.reflector.calibrate import held_out_frames
    from guides_pl.reflector.loop import Reflector

    labeled, inst_dir = labeled_and_instructor
    out = tmp_path / "tau.json"
    rates = [0.1, 0.25, 0.5, 0.75]
    assert cli(["reflector", "calibrate", "--instructor", str(inst_dir), "--data", str(labeled), "--stride", "3",
                "--rates", *map(str, rates), "--tau", "0.9", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "AUROC" in printed and "acc fired" in printed
    res = json.loads(out.read_text())
    n = res["frames"]
    assert n >= 10 and res["split"] == "valid"
    rows = res["thresholds"][: len(rates)]
    taus = [r["tau"] for r in rows]
    assert taus == sorted(taus)  # a higher trigger rate never needs a lower τ
    qs = list(res["confidence"]["quantiles"].values())
    assert qs == sorted(qs)

    # The same frames through the real Reflector (its own trigger, the rollout's inputs): each τ
    # fires on the share the calibration reported, which is the requested one up to ties.
    frames = held_out_frames([labeled], stride=3)
    assert len(frames) == n
    instructor = Instructor.from_pretrained(inst_dir, cache_size=0)
    batch = ([f["image"] for f in frames], [f["state"] for f in frames], [f["task"] for f in frames])
    for target, row in zip(rates, rows, strict=True):
        refl = Reflector(instructor, memory=None, tau=row["tau"])
        refl.generate(*batch)
        assert refl.stats.steps == n
        assert refl.stats.triggered / n == pytest.approx(row["rate"])
        confs = np.array([c for c in refl.stats.conf_before])
        distinct = len(np.unique(confs)) == len(confs)
        if distinct:  # without ties, the nearest achievable rate
            assert abs(row["rate"] - target) <= 0.5 / n + 1e-9


def test_reflector_config_calibrates_tau_at_build(labeled_and_instructor, tmp_path: Path) -> None:
    from guides_pl.instructor.inference import Instructor
    from guides_pl.reflector.calibrate import held_out_frames, score_frames
    from guides_pl.reflector.loop import ReflectorConfig

    labeled, inst_dir = labeled_and_instructor
    instructor = Instructor.from_pretrained(inst_dir, cache_size=0)
    spec = {"quantile": 0.5, "data": [str(labeled)], "stride": 3}
    cfg = ReflectorConfig.load({"store": str(tmp_path / "m.sqlite"), "tau": spec, "embedder": "hashing"})
    refl = cfg.build(instructor)
    conf = score_frames(instructor, held_out_frames([labeled], stride=3))["confidence"]
    assert refl.trigger.tau == tau_for_rate(conf, 0.5)
    bad = ReflectorConfig.load({"store": str(tmp_path / "m.sqlite"), "tau": {"rate": 0.5}, "embedder": "hashing"})
    with pytest.raises(ValueError, match="m.sqlite.*tau must be a number or"):
        bad.build(instructor)


def test_calibrate_cli_names_a_missing_file(tmp_path: Path, capsys) -> None:
    from guides_pl.cli import main as cli

    missing = tmp_path / "nope.hdf5"
    assert cli(["reflector", "calibrate", "--instructor", str(tmp_path), "--data", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err
    assert cli(["reflector", "calibrate", "--instructor", str(tmp_path), "--data", str(missing), "--rates", "2"]) == 2


@pytest.mark.slow
def test_reflector_arm_reports_trigger_rate_and_log_size(tiny_guides_ckpt, labeled_and_instructor, tmp_path: Path) -> None:
    """A Reflector arm of an experiment, rolled out for real (in process, 2 short episodes), on a
    log that already holds pairs: its rollouts.json keeps the log's size before and after, and the
    report's row and Markdown show the trigger rate and the size."""
    from guides_pl.experiments.experiment import evaluate_arm, parse_experiment_config
    from guides_pl.experiments.experiment_report import build_report, format_markdown
    from guides_pl.reflector.embed import HashingEmbedder
    from guides_pl.reflector.memory import ExecutionLog, log_size

    guides_ckpt, labeled = tiny_guides_ckpt
    _, inst_dir = labeled_and_instructor
    store = tmp_path / "memory.sqlite"
    with ExecutionLog(store, embedder=HashingEmbedder()) as log:
        log.add_many("lift the cube", [("The gripper is open above the cube.", "Lower the gripper to the cube."),
                                       ("The gripper holds the cube.", "Lift the cube.")])
    before = log_size(store)
    assert before["records"] == 2 and before["bytes"] > 0
    assert log_size(tmp_path / "none.sqlite") == {"records": 0, "pairs_seen": 0, "bytes": 0}
    cfg = parse_experiment_config({
        "name": "refl", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"), "output_dir": str(tmp_path / "runs"),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": str(labeled)}},
        "rollout": {"n_episodes": 2, "horizon": 3, "seed": 0, "n_workers": 0},
        "rollout_policy": {"source": "instructor", "instructor": {"checkpoint": str(inst_dir), "camera": "agentview"},
                           "gate": "phi", "tau_sim": 2.0, "image_size": 32, "record_oracle_agreement": True,
                           "agreement_every": 1},
        "arms": [{"name": "guides_reflector",
                  "rollout": {"reflector": {"store": str(store), "tau": 1.0, "k": 2, "embedder": "hashing"}}}],
    })
    arm = cfg.arms[0]
    data = evaluate_arm(cfg, arm, str(guides_ckpt), tmp_path / "arm")
    assert data["reflector"]["log_start"] == before
    assert data["reflector"]["log_end"]["records"] >= before["records"]
    report = build_report(cfg, cfg.arms, {"guides_reflector": {0: {"checkpoint": str(guides_ckpt), "rollouts": data}}})
    rf = report["rows"][0]["reflector"]
    assert rf["steps"] == 6 and rf["triggered"] == 6 and rf["trigger_rate"] == 1.0  # τ = 1 fires on every answer
    assert rf["tau"] == 1.0 and rf["log_start"] == before
    # every changed answer was checked against the fresh expert oracle (issue 34, item 5)
    assert rf["revised"] is not None and rf["revised"]["checked"] == rf["changed"]
    assert 0 <= rf["revised"]["agree"] <= rf["changed"] and 0 <= rf["revised"]["before_agree"] <= rf["changed"]
    md = format_markdown(report)
    assert f"It changed {rf['changed']} answers." in md
    assert "Reflector (guides_reflector): fired on 6 of 6 Instructor answers at tau 1 (trigger rate 100.0%)" in md
    assert f"execution log 2 records, {before['bytes'] / 1e6:.2f} MB at the start of the arm" in md


def test_report_has_no_reflector_line_for_other_arms() -> None:
    from guides_pl.experiments.experiment import parse_experiment_config
    from guides_pl.experiments.experiment_report import build_report, format_markdown

    cfg = parse_experiment_config({"name": "t", "base_ckpt": "b.ckpt", "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                                                                    "init_args": {"paths": "d.hdf5"}},
                                   "arms": [{"name": "guides"}]})
    rec = {"rollouts": {"summary": {"successes": 1, "episodes": 2, "success_rate": 0.5}}}
    report = build_report(cfg, cfg.arms, {"guides": {0: rec}})
    assert report["rows"][0]["reflector"] is None and "Reflector (" not in format_markdown(report)
