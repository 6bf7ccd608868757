"""`guides-pl experiment`: control vs GUIDES (and ablations) from one base checkpoint.

One YAML names the base checkpoint, the data, the fine-tune arguments shared by every arm, the
Trainer, the seeds, the rollout settings and the arms. For every seed each training arm is
fine-tuned from the same base checkpoint (control: `guidance: none`, with the epochs of the
GUIDES arm it is matched to), then every arm is rolled out on the same episode seeds, and the
side-by-side table is printed and written as JSON, Markdown and PNG
(:mod:`guides_pl.experiments.experiment_report`).

Arms (`arms:` list entries):
    name: row name.
    kind: "finetune" (default) or "base" (the base checkpoint rolled out as it is, once: it does
        not depend on the training seed; its `rollouts.json` lies in `<output_dir>/<experiment>/<arm>/`,
        with no `seed_*` folder).
    guidance: "aem" (default) or "none" (the control arm).
    finetune: GuidanceFinetune arguments overriding the shared ones (e.g. `aem: {use_task: false}`).
    data: overrides of the shared data module spec for this arm's training (e.g.
        `{init_args: {max_train_demos: null}}`: every demo of the file).
    train_from: reuse the checkpoint another arm trained (inference-only ablations).
    ablation: one of `guides_pl.experiments.ablations.ABLATIONS` (fills the fields above).
    match_epochs: arm whose E_η this arm trains for (default for `guidance: none`: the first
        `aem` arm), so control and GUIDES train equally long.
    rollout: rollout-policy options overriding the shared ones (`source: random`, `tau_sim`, ...).

The YAML is parsed by `guides_pl.experiments.experiment_config` (typed dataclasses, jsonargparse:
`__base__` and repeated `--config` composition, dotted overrides, one-line errors naming the file
and the field). Rollouts run through the evaluation layer's runner, named by `evaluator` ("module:function",
default `guides_pl.evaluation.rollout:run_rollouts`) and resolved at run time, so a config can
swap the runner and `import guides_pl.experiments.experiment` does not load robosuite.

The run is a list of stages (`experiment_plan`: each arm's fine-tune per seed, each arm's
rollouts per seed), run here one after the other, or as Ray tasks side by side with
`parallel_arms.enabled` (`guides_pl.experiments.ray_arms`), into the same folders under the same
cache keys.
"""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from guides_pl.atomic import atomic_output, atomic_write_bytes
from guides_pl.experiments.ablations import merged
from guides_pl.experiments.cache import (
    DIGEST_KEY,
    content_digests,
    file_sha256,
    inputs_digest,
    reusable,
    rollout_settings,
    stage_lock,
)
from guides_pl.experiments.diagnostics.entries import experiment_entry
from guides_pl.experiments.experiment_config import (
    ArmConfig,
    ExperimentConfig,
    ExperimentConfigError,
    load_experiment,
    parse_experiment_config,
    resolve_evaluator,
)

# the config's names, here too: `guides_pl.cli.USER_ERRORS` names the error by this module
__all__ = ["ArmConfig", "ExperimentConfig", "ExperimentConfigError", "RolloutStage", "TrainStage", "evaluate_arm",
           "experiment_plan", "load_experiment", "load_experiment_config", "parse_experiment_config",
           "run_rollout_stage", "run_train_stage", "train_arm"]

log = logging.getLogger(__name__)

_SPECS_MODULE = "guides_pl.evaluation.specs"
_ROLLOUT_MODULE = "guides_pl.evaluation.rollout"


def load_experiment_config(path: str | Path) -> ExperimentConfig:
    """The experiment one YAML (and the `__base__` chain it names) describes."""
    return load_experiment([path])


def _class_of(spec: dict[str, Any]) -> type:
    # `spec` passed the config parser: its class_path is allow-listed and names a LightningDataModule
    module_name, cls_name = spec["class_path"].rsplit(".", 1)
    return getattr(importlib.import_module(module_name), cls_name)


def _instantiate(spec: dict[str, Any]) -> Any:
    return _class_of(spec)(**(spec.get("init_args") or {}))


# ---------------------------------------------------------------------------------------------- training
def data_spec_for_seed(spec: dict[str, Any], seed: int) -> dict[str, Any]:
    """The data module spec with its shuffle seed offset by the training seed.

    `pl.seed_everything` does not reach the data module's sampler, which draws its order from
    its own `seed` argument: without this every training seed saw the same batches, and a
    control arm (no freshly initialised parameters) came out bit-identical for every seed. Seed 0 keeps the configured order (`init_args.seed`, default 0).
    A data module without a `seed` argument is left as it is.
    """
    if "seed" not in inspect.signature(_class_of(spec).__init__).parameters:
        return spec
    init_args = dict(spec.get("init_args") or {})
    init_args["seed"] = int(init_args.get("seed", 0)) + int(seed)
    return {**spec, "init_args": init_args}


GATE_KEYS = ("tau_sim", "gate", "clip_model", "gate_camera", "gate_reference", "n_action_steps")


def instructor_options_for_training(own: dict[str, Any] | None, rollout: dict[str, Any]) -> dict[str, Any]:
    """The fine-tune's Instructor options with what it leaves unset taken from the arm's rollout
    options (its Instructor and gate), so training frames are labelled as rollouts will be."""
    out = dict(rollout.get("instructor") or {})
    out.update({k: rollout[k] for k in GATE_KEYS if k in rollout})
    out.update(own or {})
    return out


def train_arm(cfg: ExperimentConfig, arm: ArmConfig, seed: int, out_dir: Path,
              schedule_override: int | None = None) -> dict[str, Any]:
    """Fine-tune one arm; returns its record (checkpoint path, schedule, counts, train time).
    Under the arm folder's lock: a second run into the same folder waits, then reuses the result."""
    with stage_lock(out_dir / ".train.lock", f"{arm.name} seed {seed} (training)"):
        return _train_arm(cfg, arm, seed, out_dir, schedule_override)


def _train_arm(cfg: ExperimentConfig, arm: ArmConfig, seed: int, out_dir: Path,
               schedule_override: int | None) -> dict[str, Any]:
    import lightning.pytorch as pl

    from guides_pl.guidance.finetune import GuidanceFinetune

    ckpt = out_dir / "final.ckpt"
    args = merged(cfg.finetune, arm.finetune)
    args["guidance"] = arm.guidance
    if args.get("instruction_source") in ("instructor", "mixed"):
        args["instructor"] = instructor_options_for_training(args.get("instructor"), merged(cfg.rollout_policy, arm.rollout))
    if schedule_override is not None:
        args["schedule_override"] = schedule_override
    from guides_pl.zoo.resolve import resolve_path

    data_spec = data_spec_for_seed(merged(cfg.data, arm.data) if arm.data else cfg.data, seed)
    digest = inputs_digest({"finetune": args, "seed": seed, "base": file_sha256(resolve_path(cfg.base_ckpt)),
                            "data": data_spec, "trainer": cfg.trainer,
                            "content": content_digests((data_spec.get("init_args") or {}).get("paths"),
                                                       args.get("instructor"))})
    pl.seed_everything(seed, workers=True)
    module = GuidanceFinetune(cfg.base_ckpt, **args)
    record = {"checkpoint": str(ckpt), "schedule": module.schedule.to_dict(), "eta_params": module.eta_params,
              "theta_params": module.theta_params, "guidance": arm.guidance, "seed": seed, DIGEST_KEY: digest}
    if reusable([ckpt], out_dir / "train.json", digest):
        log.info("%s seed %d: %s exists, not retrained", arm.name, seed, ckpt)
        record["train_time_s"] = json.loads((out_dir / "train.json").read_text()).get("train_time_s") if (
            out_dir / "train.json").is_file() else None
        return record
    from lightning.pytorch.loggers import CSVLogger

    trainer_kwargs = {"enable_checkpointing": False, "enable_progress_bar": False, **cfg.trainer}
    trainer_kwargs.pop("max_epochs", None)  # E_η decides (the module's FollowGuidanceSchedule)
    trainer = pl.Trainer(**trainer_kwargs, default_root_dir=str(out_dir), logger=CSVLogger(str(out_dir), name="logs"),
                         max_epochs=module.schedule.epochs)
    dm = _instantiate(data_spec)
    t0 = time.perf_counter()
    trainer.fit(module, dm)
    record["train_time_s"] = time.perf_counter() - t0
    record["epochs_trained"] = module.epochs_trained()
    with atomic_output(ckpt) as tmp:
        trainer.save_checkpoint(str(tmp))
    atomic_write_bytes(out_dir / "train.json", json.dumps(record, indent=2).encode())
    return record


# ---------------------------------------------------------------------------------------------- rollouts
def evaluate_arm(cfg: ExperimentConfig, arm: ArmConfig, checkpoint: str, out_dir: Path) -> dict[str, Any]:
    """Roll out one arm's checkpoint on the experiment's episode seeds; returns the result dict.
    An episode that cannot run for a configuration reason (its policy or env cannot be built)
    stops the experiment there: `ExperimentConfigError`, nothing cached."""
    with stage_lock(out_dir / ".rollouts.lock", f"{arm.name} (rollouts)"):
        try:
            return _evaluate_arm(cfg, arm, checkpoint, out_dir)
        except ValueError as err:
            if type(err).__name__ != "RolloutConfigError":  # guides_pl.evaluation.results (loaded at run time)
                raise
            raise ExperimentConfigError(cfg.source, f"arm {arm.name}: {err}") from err


def _evaluate_arm(cfg: ExperimentConfig, arm: ArmConfig, checkpoint: str, out_dir: Path) -> dict[str, Any]:
    result_path = out_dir / "rollouts.json"
    specs = importlib.import_module(_SPECS_MODULE)
    rollout = importlib.import_module(_ROLLOUT_MODULE)
    from guides_pl.zoo.resolve import resolve_path

    base = resolve_path(cfg.base_ckpt)
    env_args = specs.env_args_from_checkpoint(base)
    if arm.kind == "base":
        entry = "checkpoint"
        spec = specs.PolicySpec(entry=entry, checkpoint=base, options={})
    else:
        opts = merged({"dataset": cfg.data_paths}, merged(cfg.rollout_policy, arm.rollout))
        # "reflector" options switch the arm to GUIDES + Reflector; the builders add the diagnostics
        entry = "reflective" if opts.get("reflector") else "guided"
        spec = specs.PolicySpec(entry=experiment_entry(entry), checkpoint=checkpoint, options=opts)
    # the alias, not the builder's path: rollouts cached before the diagnostics moved stay valid
    digest = inputs_digest({"entry": entry, "checkpoint": file_sha256(spec.checkpoint) if spec.checkpoint else None,
                            "options": spec.options,
                            "rollout": rollout_settings(cfg.rollout),
                            "content": content_digests(spec.options.get("dataset"),
                                                       spec.options.get("instructor") if spec.options.get(
                                                           "source", "instructor") == "instructor" else None)})
    if reusable([result_path], result_path, digest):
        cached = json.loads(result_path.read_text())
        errors = int((cached.get("summary") or {}).get("errors", 0))
        if not errors:
            return cached
        # crashed / timed-out episodes are not failures of the policy: roll the arm out again
        log.warning("%s: %d of its cached episodes errored; rolling the arm out again", result_path, errors)
    rcfg = rollout.RolloutConfig(**{**cfg.rollout, "video_dir": str(out_dir / "videos")})
    store = _reflector_store(spec.options) if entry == "reflective" else None
    log_start = _log_size(store) if store else None
    result = resolve_evaluator(cfg.evaluator, cfg.source)(spec, env_args, rcfg, task=arm.name)
    data = result.to_dict()
    if store:  # the execution log before and after the arm's episodes (the report's Reflector line)
        data["reflector"] = {"store": store, "log_start": log_start, "log_end": _log_size(store)}
    data[DIGEST_KEY] = digest
    atomic_write_bytes(result_path, json.dumps(data, indent=2, default=str).encode())
    return data


def _reflector_store(options: dict[str, Any]) -> str:
    """The execution-log path of a Reflector arm's options (a mapping, a YAML/JSON file or a store
    path), seeded first from the config's `seed_data` (idempotent: the workers' own seeding is then
    a no-op), so the arm's `log_start` counts the seeded records."""
    from guides_pl.reflector.loop import ReflectorConfig

    spec = options["reflector"]
    cfg = ReflectorConfig.load(dict(spec) if isinstance(spec, dict) else spec)
    cfg.seed_store()
    return cfg.store


def _log_size(store: str) -> dict[str, Any]:
    from guides_pl.reflector.memory.store import log_size

    return log_size(store)


# ---------------------------------------------------------------------------------------------- driver
def arm_leverage(cfg: ExperimentConfig, checkpoint: str, out_dir: Path) -> dict[str, Any]:
    """How much the arm's instruction steers its action on validation windows
    (`guides_pl.experiments.diagnostics.leverage.guidance_leverage`), cached in
    `out_dir/leverage.json` beside the checkpoint it was measured on, keyed by the checkpoint's and
    data's content."""
    from guides_pl.experiments.diagnostics.leverage import cached_guidance_leverage

    with stage_lock(out_dir / ".leverage.lock", f"{out_dir} (leverage)"):  # a second run reuses it
        return cached_guidance_leverage(out_dir / "leverage.json", str(checkpoint), cfg.data_paths)


@dataclass(frozen=True)
class TrainStage:
    """One arm's fine-tune for one training seed; `match`: the arm trained before it (same seed)
    whose E_η it trains for (None: its own schedule)."""

    arm: ArmConfig
    seed: int
    out_dir: Path
    match: str | None = None


@dataclass(frozen=True)
class RolloutStage:
    """One arm's rollouts for one training seed; `source`: the training arm whose checkpoint it
    rolls out (None: the base checkpoint)."""

    arm: ArmConfig
    seed: int
    out_dir: Path
    source: str | None = None


def experiment_plan(cfg: ExperimentConfig, arms: list[str] | None = None
                    ) -> tuple[list[ArmConfig], list[TrainStage | RolloutStage]]:
    """(the selected arms, the stages in the order the local runner runs them). A stage depends
    only on stages before it (a `TrainStage` named by `match` or `source`, same seed): the Ray
    runner (`guides_pl.experiments.ray_arms`) runs the rest of them side by side."""
    selected = [a for a in cfg.arms if arms is None or a.name in arms]
    first_aem = next((a.name for a in cfg.arms if a.trains and a.guidance == "aem"), None)
    # a control arm run alone (`--arms control`) still needs its GUIDES arm's E_η (loaded, not
    # retrained, when that arm's checkpoint exists): without it control got its own schedule
    matched = {a.match_epochs or (first_aem if a.guidance == "none" else None) for a in selected if a.trains}
    needed = {a.name for a in selected} | {a.train_from for a in selected if a.train_from} | (matched - {None})
    root = Path(cfg.output_dir) / cfg.name
    stages: list[TrainStage | RolloutStage] = []
    for seed in cfg.seeds:
        # GUIDES arms first: the control arms take their E_η.
        order = sorted((a for a in cfg.arms if a.trains and a.name in needed), key=lambda a: a.guidance != "aem")
        for i, arm in enumerate(order):
            match = arm.match_epochs or (first_aem if arm.guidance == "none" else None)
            earlier = {a.name for a in order[:i]}  # an arm not trained before this one gives no E_η
            stages.append(TrainStage(arm, seed, root / arm.name / f"seed_{seed}", match if match in earlier else None))
        for arm in selected:
            if arm.kind == "base":
                # The base checkpoint does not depend on the training seed and its episodes are
                # seeded by episode index: rolling it out per seed would repeat the same episodes
                # and count them again in the pooled n. One rollout, under the first seed.
                if seed == cfg.seeds[0]:
                    stages.append(RolloutStage(arm, seed, root / arm.name))
            else:
                stages.append(RolloutStage(arm, seed, root / arm.name / f"seed_{seed}", arm.train_from or arm.name))
    return selected, stages


def run_train_stage(cfg: ExperimentConfig, stage: TrainStage, matched: dict[str, Any] | None,
                    skip_rollouts: bool = False) -> dict[str, Any]:
    """Fine-tune `stage`'s arm (for the epochs of `matched`, the record of its `match` arm) and,
    for a GUIDES arm with rollouts to come, measure its leverage; returns its record."""
    override = matched["schedule"]["epochs"] if matched else None
    t0 = time.perf_counter()
    rec = train_arm(cfg, stage.arm, stage.seed, stage.out_dir, schedule_override=override)
    rec["train_wall_s"] = time.perf_counter() - t0  # this run's stage time (cost report)
    if stage.arm.guidance == "aem" and not skip_rollouts:
        rec["leverage"] = arm_leverage(cfg, rec["checkpoint"], stage.out_dir)
    return rec


def run_rollout_stage(cfg: ExperimentConfig, stage: RolloutStage, trained: dict[str, Any] | None,
                      skip_rollouts: bool = False) -> dict[str, Any]:
    """The arm's record for the seed: its training record (`trained`, None for the base arm) with
    its rollouts added (none with `skip_rollouts`)."""
    rec = dict(trained) if trained is not None else {"checkpoint": cfg.base_ckpt, "seed": stage.seed}
    if not skip_rollouts:
        t0 = time.perf_counter()
        rec["rollouts"] = evaluate_arm(cfg, stage.arm, rec["checkpoint"], stage.out_dir)
        rec["rollout_wall_s"] = time.perf_counter() - t0
    return rec
