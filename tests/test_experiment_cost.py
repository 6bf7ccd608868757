"""Cost in the experiment report: wall time per arm and per stage (train, rollout)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guides_pl.experiments.experiment import parse_experiment_config
from guides_pl.experiments.experiment_report import build_report, format_markdown

# a data module spec the config parser accepts (the file is never opened by these tests)
DATA = {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": "d.hdf5"}}


def test_report_sums_stage_times_over_seeds() -> None:
    cfg = parse_experiment_config({"name": "t", "base_ckpt": "b.ckpt", "data": DATA, "seeds": [0, 1],
                                   "arms": [{"name": "guides"}, {"name": "random", "ablation": "random_guidance"}]})

    def rec(train: float, rollout: float) -> dict:
        return {"train_time_s": train, "train_wall_s": train + 1.0, "rollout_wall_s": rollout + 0.5,
                "rollouts": {"summary": {"successes": 1, "episodes": 2, "success_rate": 0.5, "wall_time_s": rollout}}}

    # the inference-only arm carries its reference's training record: not its cost
    records = {"guides": {0: rec(10.0, 4.0), 1: rec(12.0, 6.0)}, "random": {0: rec(10.0, 3.0), 1: rec(12.0, 5.0)}}
    report = build_report(cfg, cfg.arms, records)
    guides, rand = report["rows"]
    assert guides["cost"] == pytest.approx({"train_s": 22.0, "rollout_s": 10.0, "train_wall_s": 24.0, "rollout_wall_s": 11.0})
    assert rand["cost"]["train_s"] == 0.0 and rand["cost"]["rollout_s"] == 8.0
    assert report["cost"]["train_s"] == 22.0 and report["cost"]["rollout_s"] == 18.0
    md = format_markdown(report)
    assert md.splitlines()[2].endswith("| train s | rollout s |")
    assert "| 22 | 10 |" in md and "| — | 8 |" in md
    assert "train 22 s, rollout 18 s, total 40 s" in md


@pytest.mark.slow
def test_run_experiment_records_stage_wall_times(tiny_guides_ckpt: tuple[Path, Path], tmp_path: Path) -> None:
    from guides_pl.experiments.runner import run_experiment

    guides_ckpt, labeled = tiny_guides_ckpt
    cfg = parse_experiment_config({
        "name": "cost", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"), "output_dir": str(tmp_path / "runs"),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                 "init_args": {"paths": str(labeled), "frame_stack": 4, "batch_size": 16, "train_filter_key": None,
                               "valid_filter_key": None}},
        "finetune": {"aem": {"d_aem": 8}, "eta_budget": None, "min_epochs": 1},
        "trainer": {"accelerator": "cpu", "enable_model_summary": False},
        "rollout": {"n_episodes": 1, "horizon": 3, "seed": 7, "n_workers": 0},
        "arms": [{"name": "base", "kind": "base"}, {"name": "control", "guidance": "none"}],
    })
    report = run_experiment(cfg)
    rows = {r["arm"]: r for r in report["rows"]}
    c = rows["control"]["cost"]
    assert c["train_s"] > 0 and c["train_wall_s"] >= c["train_s"] and c["rollout_s"] > 0 and c["rollout_wall_s"] > 0
    assert rows["base"]["cost"]["train_s"] == 0 and rows["base"]["cost"]["rollout_s"] > 0
    written = json.loads((tmp_path / "runs" / "cost" / "results.json").read_text())
    assert written["cost"]["rollout_s"] == pytest.approx(report["cost"]["rollout_s"])
    assert rows["control"]["outcomes"] == {"0": {"7": 0}} or rows["control"]["outcomes"] == {"0": {"7": 1}}
    # a second run reuses the cached stages: the measured costs stay, this run's wall time is small
    again = {r["arm"]: r for r in run_experiment(cfg)["rows"]}
    assert again["control"]["cost"]["train_s"] == pytest.approx(c["train_s"])
    assert again["control"]["cost"]["rollout_wall_s"] < c["rollout_wall_s"]
