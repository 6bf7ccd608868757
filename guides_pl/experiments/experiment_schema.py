"""The experiment YAML's schema: typed dataclasses jsonargparse checks field by field (the parser
`fit`'s LightningCLI uses), and the parsers built from them.

`ExperimentFields` is the top level, with `ArmFields` per arm, `FinetuneConfig` (with `AEMConfig`)
for the fine-tune arguments, `guides_pl.evaluation.rollout.RolloutConfig` for `rollout:`,
`ParallelArmsConfig` for `parallel_arms:` (arms as Ray tasks),
`guides_pl.experiments.diagnostics.options.ExperimentRolloutConfig` (the method's
`GuidedRolloutConfig` plus the diagnostics) for `rollout_policy:` and each arm's `rollout:`; the
`pl.Trainer` signature for `trainer:` and a `LightningDataModule` subclass for `data:` are added
by `experiment_parser`. Composition, validation and the runtime config are
`guides_pl.experiments.experiment_config`'s.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any, Literal

from guides_pl.evaluation.rollout import RolloutConfig
from guides_pl.experiments.config_checks import DEFAULT_EVALUATOR
from guides_pl.experiments.diagnostics.options import ExperimentRolloutConfig

__all__ = ["AEMConfig", "ArmFields", "ExperimentFields", "FinetuneConfig", "ParallelArmsConfig", "arm_parser",
           "experiment_parser"]


@dataclass
class AEMConfig:
    """ψ_η's shape (`guides_pl.guidance.finetune.AEM_DEFAULTS`; a test keeps the two equal)."""

    d_aem: int = 64
    n_heads: int = 4
    ffn_hidden: int | None = None
    use_task: bool = True
    task_tokens: bool = True
    dropout: float = 0.0


@dataclass
class FinetuneConfig:
    """`GuidanceFinetune`'s arguments an experiment sets (the base checkpoint, `guidance` and the
    matched schedule come from the experiment and its arm; a test keeps these in step with the
    module's signature)."""

    inject_at: str | None = None
    trainable: Literal["decoder", "all"] = "decoder"
    optimizer: Literal["finetune", "base"] = "finetune"
    instruction_source: Literal["labels", "instructor", "mixed"] = "labels"
    mixed_p: float = 0.5
    instruction_field: Literal["next_action", "condition"] = "next_action"
    instructor: dict[str, Any] | None = None
    text_encoder: str | None = None
    aem: AEMConfig = field(default_factory=AEMConfig)
    lr: float = 1.0e-4
    aem_lr: float | None = None
    weight_decay: float = 0.01
    aem_weight_decay: float | None = None
    betas: list[float] | None = None
    base_epochs: int | None = None
    schedule_fraction: float | None = None
    min_epochs: int = 1
    max_epochs: int | None = None
    eta_budget: float | None = 0.01
    epoch_every_n_steps: int | str | None = "base"
    ema: bool | None = None
    follow_schedule: bool = True


@dataclass
class ArmFields:
    """One arm (see `guides_pl.experiments.experiment`): `finetune` and `rollout` override the
    shared sections; `ablation` (and `reference`) fill fields from
    `guides_pl.experiments.ablations.ABLATIONS`."""

    name: str
    kind: Literal["finetune", "base"] = "finetune"
    guidance: Literal["aem", "none"] = "aem"
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    #: overrides of the shared `data` for this arm's training (`{init_args: {max_train_demos: null}}`);
    #: checked as the merged data module spec
    data: dict[str, Any] | None = None
    train_from: str | None = None
    match_epochs: str | None = None
    rollout: ExperimentRolloutConfig = field(default_factory=ExperimentRolloutConfig)
    description: str = ""
    ablation: str | None = None
    reference: str | None = None


@dataclass
class ParallelArmsConfig:
    """`parallel_arms:`: the experiment's stages (each arm's fine-tune per seed, each arm's
    rollouts per seed) as Ray tasks, side by side where the cluster has room
    (`guides_pl.experiments.ray_arms`; needs `rollout.backend: ray`, and `rollout.address` names
    the cluster). A stage waits only for what it needs: an arm's rollouts for its fine-tune (or
    its `train_from` arm's), a control arm's fine-tune for the arm whose E_η it matches. Results
    go to the local runner's folders under the same cache keys, so the table is the same
    whichever ran it. One fine-tune on many devices or machines is Lightning's (`trainer:
    {strategy: ddp, devices: N, num_nodes: M}`), not this."""

    #: run the stages as Ray tasks (False: one after the other in this process)
    enabled: bool = False
    #: CPUs each task holds; an arm's rollouts run on min(rollout.n_workers, cpus) local worker
    #: processes inside its task (rollout.n_workers 0: in the task's process)
    cpus: float = 1.0
    #: GPUs each fine-tune task holds (rollout tasks hold none: the env step runs on the CPU)
    gpus: float = 0.0


@dataclass
class ExperimentFields:
    """The experiment file's top level (`data:` and `trainer:` are added from Lightning's own
    classes by `experiment_parser`)."""

    name: str | None = None
    description: str = ""
    #: "test": a reported table, refused on selection seeds; "selection": a run that chooses
    #: something (a recipe, a rate), refused on test seeds (guides_pl.experiments.selection)
    purpose: Literal["test", "selection"] = "test"
    base_ckpt: str | None = None
    output_dir: str = "runs/experiments"
    evaluator: str = DEFAULT_EVALUATOR
    seeds: list[int] = field(default_factory=lambda: [0])
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    rollout_policy: ExperimentRolloutConfig = field(default_factory=ExperimentRolloutConfig)
    arms: list[ArmFields] = field(default_factory=list)
    parallel_arms: ParallelArmsConfig = field(default_factory=ParallelArmsConfig)


@functools.lru_cache(maxsize=1)
def experiment_parser() -> Any:
    """The jsonargparse parser of an experiment config (built once: it imports Lightning)."""
    from jsonargparse import ActionConfigFile, ArgumentParser
    from lightning.pytorch import LightningDataModule, Trainer

    p = ArgumentParser(prog="guides-pl experiment", exit_on_error=False, allow_abbrev=False)
    p.add_argument("--config", action=ActionConfigFile)  # fed by `compose`, one per file, in order
    p.add_class_arguments(ExperimentFields, None, fail_untyped=True)
    p.add_subclass_arguments(LightningDataModule, "data", required=False)
    p.add_class_arguments(Trainer, "trainer", fail_untyped=False)
    return p


@functools.lru_cache(maxsize=1)
def arm_parser() -> Any:
    from jsonargparse import ArgumentParser

    p = ArgumentParser(exit_on_error=False)
    p.add_class_arguments(ArmFields, None)
    return p
