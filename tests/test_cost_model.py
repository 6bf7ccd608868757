"""benchmarks/cost_model.py + cost_measure.py: per-stage costs read from a real tiny experiment's
records, and the wall time they predict for that run and for a larger one."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tools():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module("cost_measure"), importlib.import_module("cost_model")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


@pytest.mark.slow
def test_costs_of_a_real_run_predict_its_stages(tiny_guides_ckpt: tuple[Path, Path], tmp_path: Path) -> None:
    from guides_pl.experiments.experiment import parse_experiment_config
    from guides_pl.experiments.runner import run_experiment

    measure, model = _tools()
    guides_ckpt, labeled = tiny_guides_ckpt
    cfg = parse_experiment_config({
        "name": "cost", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"), "output_dir": str(tmp_path / "runs"),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                 "init_args": {"paths": str(labeled), "frame_stack": 4, "batch_size": 16, "train_filter_key": None,
                               "valid_filter_key": None}},
        "finetune": {"eta_budget": None, "min_epochs": 1},
        "trainer": {"accelerator": "cpu", "enable_model_summary": False},
        "rollout": {"n_episodes": 2, "horizon": 4, "seed": 7, "n_workers": 0},
        "arms": [{"name": "base", "kind": "base"}, {"name": "control", "guidance": "none"}],
    })
    report = run_experiment(cfg)
    costs = measure.experiment_costs(tmp_path / "runs" / "cost", wall_s=None)
    control, base = costs["roles"]["control"], costs["roles"]["base"]
    rec = report["rows"][1]
    assert base["train"] is None and control["train"]["epochs"] == rec["epochs"] >= 1
    # steps per epoch from the fit's own log; seconds per step x steps = the fit's time
    t = control["train"]
    assert t["step_s"] * t["epochs"] * t["steps_per_epoch"] == pytest.approx(rec["train_time_s"])
    assert control["rollout"]["mean_length"] <= 4 and control["rollout"]["queries_per_step"] == 0

    # the same plan recomposes the run's stage times (train + rollout walls of every arm)
    plan = model.Plan([("base", "base", False), ("control", "control", True)], [0], 2, 4, 0)
    rows = model.predict(costs, plan, cores=2)
    stage_wall = sum(r["cost"]["train_wall_s"] + r["cost"]["rollout_wall_s"] for r in report["rows"])
    assert sum(r.seconds for r in rows) == pytest.approx(stage_wall, rel=1e-6)

    # two seeds: the control arm trains and rolls out twice, the base is rolled out once
    two = model.predict(costs, model.Plan(plan.arms, [0, 1], 2, 4, 0), cores=2)
    by = {r.stage: r for r in two}
    assert by["fine-tune step"].count == pytest.approx(2 * t["epochs"] * t["steps_per_epoch"])
    assert by["rollout worker start-up"].count == 3 and by["episode reset + bookkeeping"].count == 6
    env_s = {role: 2 * costs["roles"][role]["rollout"]["mean_length"] * costs["roles"][role]["rollout"]["env_ms"] / 1e3
             for role in ("base", "control")}  # one rollout run: episodes x mean length x env step
    assert by["env step"].work_s == pytest.approx(env_s["base"] + 2 * env_s["control"])
    # a GPU shortens only the fine-tune
    fast = {r.stage: r for r in model.predict(costs, plan, cores=2, gpus=1, gpu_speedup=10.0)}
    slow = {r.stage: r for r in rows}
    assert fast["fine-tune step"].seconds == pytest.approx(slow["fine-tune step"].seconds / 10)
    assert fast["env step"].seconds == pytest.approx(slow["env step"].seconds)


def test_rollout_costs_split_the_instructor_share() -> None:
    measure, _ = _tools()
    ep = {"length": 10, "time_env_s": 0.2, "time_policy_s": 0.15, "time_instructor_s": 0.1, "time_total_s": 1.45,
          "guidance": {"source_calls": 2.0, "lazy_render_time_s": 0.05, "oracle_time_s": 0.0}}
    rc = measure.rollout_costs({"episodes": [ep, ep], "n_workers": 2, "horizon": 20, "summary": {"wall_time_s": 3.0}})
    # the worker counts the lazy render as env time: it belongs to the query here
    assert rc["env_ms"] == pytest.approx(15.0) and rc["policy_ms"] == pytest.approx(15.0)
    assert rc["query_ms"] == pytest.approx(75.0) and rc["queries_per_step"] == pytest.approx(0.2)
    assert rc["reset_s"] == pytest.approx(1.0) and rc["startup_s"] == pytest.approx(3.0 - 2.9 / 2)
    with pytest.raises(ValueError, match="no episodes"):
        measure.rollout_costs({"episodes": [], "summary": {"wall_time_s": 1.0}})
