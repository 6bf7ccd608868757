"""An experiment's arms side by side as Ray tasks (`parallel_arms: {enabled: true}` with
`rollout.backend: ray`; `guides-pl experiment --backend ray --parallel-arms`).

The local runner (`guides_pl.experiments.runner.run_experiment`) runs the stages of
`experiment_plan` one after the other. Here each stage is a Ray task holding
`parallel_arms.cpus` CPUs (and `parallel_arms.gpus` GPUs for a fine-tune), so independent stages
run at once wherever the cluster has room:

- a `TrainStage` (one arm's fine-tune for one seed, and its leverage) waits only for the fine-tune
  whose E_η it matches (a control arm waits for its GUIDES arm, same seed);
- a `RolloutStage` waits only for the fine-tune whose checkpoint it rolls out (its own, or its
  `train_from` arm's); the base arm's rollouts wait for nothing.

A dependency is an `ObjectRef` passed as an argument: Ray starts the task once that record
exists. Each task runs the local runner's own stage function (`run_train_stage`,
`run_rollout_stage`) into the same folder, under the same stage locks and the same cache keys
(`guides_pl.experiments.cache`: backend, address and worker count are not in them), so a stage
the local runner cached is reused here and the other way round, and the table is the same
whichever ran it. An arm's episodes run inside its task on the local pool
(min(rollout.n_workers, cpus) worker processes; rollout.n_workers 0: in the task's process):
episode i is reseeded from `seed + i` alone, as everywhere.

Files travel by path, as for the Ray rollout backend (`guides_pl.evaluation.ray_backend`): on a
cluster every node needs the same paths (a shared file system; the stage locks are `flock`s,
which a shared file system must honour across nodes) and guides-pl installed. A task whose worker
dies is run once more by Ray (`max_retries=1`); a stage writes its outputs atomically, so the
rerun reuses them or redoes the stage. A fine-tune in a task uses the threads Ray gives it
(OMP_NUM_THREADS = its `cpus` unless set): torch's CPU reductions depend on the thread count, so
a fine-tune is bit-identical to the local runner's where the thread counts match.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

from guides_pl.experiments.config_checks import ExperimentConfigError
from guides_pl.experiments.experiment import (
    ExperimentConfig,
    RolloutStage,
    TrainStage,
    run_rollout_stage,
    run_train_stage,
)
from guides_pl.experiments.experiment_schema import ParallelArmsConfig

__all__ = ["run_stages_on_ray", "task_rollout_settings"]

log = logging.getLogger(__name__)


def task_rollout_settings(rollout: dict[str, Any], cpus: float) -> dict[str, Any]:
    """`rollout:` as a task runs it: the local pool on the task's own CPUs. Only settings that do
    not decide outcomes change (`cache.OUTCOME_FREE_ROLLOUT_KEYS`), so the cache key is the same."""
    out = {k: v for k, v in rollout.items() if k != "address"}
    n_workers = int(out.get("n_workers", 1))
    out.update(backend="local", n_workers=min(n_workers, max(1, int(cpus))) if n_workers > 0 else 0)
    return out


def _train_task(cfg: ExperimentConfig, stage: TrainStage, matched: dict[str, Any] | None,
                skip_rollouts: bool) -> dict[str, Any]:
    _log_to_stderr()
    return run_train_stage(cfg, stage, matched, skip_rollouts)


def _rollout_task(cfg: ExperimentConfig, stage: RolloutStage, trained: dict[str, Any] | None, cpus: float,
                  skip_rollouts: bool) -> dict[str, Any]:
    _log_to_stderr()
    local = dataclasses.replace(cfg, rollout=task_rollout_settings(cfg.rollout, cpus))
    return run_rollout_stage(local, stage, trained, skip_rollouts)


def _log_to_stderr() -> None:
    # a Ray worker starts with Python's default logging (warnings only); Ray forwards its stderr
    from guides_pl.progress import configure_cli_logging

    configure_cli_logging(logging.INFO)


def _check_room(ray: Any, opts: ParallelArmsConfig, cfg: ExperimentConfig) -> None:
    """A task asking for more than the whole cluster has would wait forever: refuse it now."""
    have = ray.cluster_resources()
    for what, need in (("CPU", opts.cpus), ("GPU", opts.gpus)):
        if need > have.get(what, 0.0):
            raise ExperimentConfigError(cfg.source, f"parallel_arms.{what.lower()}s={need:g}: the Ray cluster has "
                                                    f"{have.get(what, 0.0):g} {what}s, so no task could start")


def run_stages_on_ray(cfg: ExperimentConfig, stages: list[TrainStage | RolloutStage],
                      skip_rollouts: bool = False) -> list[dict[str, Any]]:
    """Run `stages` (in `experiment_plan`'s order, each after what it depends on) as Ray tasks;
    returns the rollout stages' records in their order, as the local runner does. The first
    task that fails cancels the others; a configuration error is raised as itself."""
    from guides_pl.evaluation.ray_backend import connect

    opts = cfg.parallel_arms  # its ranges and the Ray backend it needs were checked at load
    if not opts.enabled:
        raise ValueError("run_stages_on_ray: parallel_arms is not enabled in this config")
    ray = connect((cfg.rollout or {}).get("address"))
    _check_room(ray, opts, cfg)
    train = ray.remote(_train_task).options(num_cpus=opts.cpus, num_gpus=opts.gpus, max_retries=1)
    rollout = ray.remote(_rollout_task).options(num_cpus=opts.cpus, max_retries=1)
    cfg_ref = ray.put(cfg)
    trained: dict[tuple[str, int], Any] = {}
    pending: list[Any] = []
    results: list[Any] = []
    for stage in stages:
        if isinstance(stage, TrainStage):
            dep = trained[(stage.match, stage.seed)] if stage.match else None
            trained[(stage.arm.name, stage.seed)] = ref = train.remote(cfg_ref, stage, dep, skip_rollouts)
        else:
            dep = trained[(stage.source, stage.seed)] if stage.source else None
            ref = rollout.remote(cfg_ref, stage, dep, opts.cpus, skip_rollouts)
            results.append(ref)
        pending.append(ref)
    log.info("experiment %s: %d stages as Ray tasks (%g CPUs, %g GPUs each; cluster %s)", cfg.name, len(stages),
             opts.cpus, opts.gpus, ray.cluster_resources())
    _wait_all(ray, pending)
    return ray.get(results)


def _wait_all(ray: Any, pending: list[Any]) -> None:
    """Wait for every task; on the first failure cancel the rest and raise its error (an
    `ExperimentConfigError` as itself, not wrapped in Ray's `RayTaskError`)."""
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        try:
            ray.get(done[0])
        except Exception as err:
            for ref in pending:
                ray.cancel(ref)
            cause = getattr(err, "cause", None)
            if isinstance(cause, ExperimentConfigError):
                raise ExperimentConfigError(cause.where, cause.message) from err
            raise
