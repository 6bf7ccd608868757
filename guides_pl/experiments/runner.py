"""The experiment driver: plan the stages (`experiment.experiment_plan`), run them in this
process in order, or as Ray tasks side by side with `parallel_arms.enabled`
(`guides_pl.experiments.ray_arms`), into the same folders under the same cache keys; then write
the report. It sits above both runners, so neither imports the other."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from guides_pl.experiments.experiment import (
    ExperimentConfig,
    RolloutStage,
    TrainStage,
    experiment_plan,
    run_rollout_stage,
    run_train_stage,
)

__all__ = ["run_experiment"]


def run_experiment(cfg: ExperimentConfig, arms: list[str] | None = None, skip_rollouts: bool = False) -> dict[str, Any]:
    """Train and evaluate every arm for every seed; write and return the report dict. With
    `parallel_arms.enabled` (and `rollout.backend: ray`) the stages run as Ray tasks
    (`guides_pl.experiments.ray_arms`), into the same folders under the same cache keys."""
    from guides_pl.experiments.experiment_report import build_report, write_report
    selected, stages = experiment_plan(cfg, arms)
    if cfg.parallel_arms.enabled:
        from guides_pl.experiments.ray_arms import run_stages_on_ray

        results = run_stages_on_ray(cfg, stages, skip_rollouts)
    else:
        results, trained = [], {}
        for stage in stages:
            if isinstance(stage, TrainStage):
                matched = trained.get((stage.match, stage.seed)) if stage.match else None
                trained[(stage.arm.name, stage.seed)] = run_train_stage(cfg, stage, matched, skip_rollouts)
            else:
                source = trained.get((stage.source, stage.seed), {}) if stage.source else None
                results.append(run_rollout_stage(cfg, stage, source, skip_rollouts))
    records: dict[str, dict[int, dict[str, Any]]] = {}
    for stage, rec in zip((s for s in stages if isinstance(s, RolloutStage)), results, strict=True):
        records.setdefault(stage.arm.name, {})[stage.seed] = rec
    report = build_report(cfg, selected, records)
    write_report(report, Path(cfg.output_dir) / cfg.name)
    return report
