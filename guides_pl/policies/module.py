"""`BasePolicyModule`: the Lightning side shared by every base policy.

A subclass supplies one thing, :meth:`BasePolicyModule.make_policy` (shape_meta + normalizer →
:class:`~guides_pl.policies.guidable.GuidablePolicy`), plus the class attributes `architecture` and
`config_class` (a dataclass whose fields are the policy's hyper-parameters). This class does the
rest: lazy construction from the data module (`configure_model`), training / validation loss,
AdamW + LR schedule, robomimic's epoch definition, checkpoint metadata and exact resume (RNG
states), `init_from` warm starts, and wrapping a policy loaded from a checkpoint (:meth:`wrap`).

Checkpoint metadata (``checkpoint["guides_pl"]``, see docs/architecture.md)::

    {"kind": "base-policy", "format_version": 1, "architecture": str, "class_path": str,
     "config": dict, "shape_meta": dict, "normalization": dict, "env_args": dict | None,
     "task_descriptions": list[str], "epochs_trained": int, "global_step": int,
     "epoch_definition": {"kind": "gradient_steps", "steps": N} | {"kind": "dataset_pass"},
     "wandb_run_id": str | None, "source": dict | None}
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, ClassVar

import lightning.pytorch as pl
import torch
from torch import nn

from guides_pl.policies.checkpoint_build import load_weights_into, plain_shape_meta
from guides_pl.policies.checkpoint_io import BASE_POLICY_KIND, METADATA_KEY
from guides_pl.policies.config_fields import config_from_dict
from guides_pl.policies.epochs import define_epoch, epoch_definition, epochs_trained
from guides_pl.policies.guidable import GuidablePolicy
from guides_pl.policies.normalizer import Normalizer
from guides_pl.policies.rng import capture_training_rng, restore_training_rng

RNG_KEY = "guides_pl_rng"
FORMAT_VERSION = 1
# "multistep" and "linear_epochs" step per epoch (robomimic's two); the others per gradient step.
LR_SCHEDULERS = ("constant", "constant_with_warmup", "linear", "cosine", "multistep", "linear_epochs")
OPTIMIZERS = ("adamw", "adam")
# AdamW of every training module (robomimic's bc_transformer template): the base policies' and
# the guidance fine-tune's defaults, and those of a base checkpoint that does not say (robomimic's).
ADAMW_DEFAULTS: dict[str, Any] = {"lr": 1e-4, "weight_decay": 0.01, "betas": (0.9, 0.999)}


def adamw(params: Any, lr: float, weight_decay: float, betas: Sequence[float], *,
          fused: bool = False, kind: str = "adamw") -> torch.optim.Optimizer:
    """AdamW (or, `kind="adam"`, Adam with L2 `weight_decay`: robomimic's default) over `params`
    (parameters or parameter groups). `fused`: one fused kernel per step where the device has one
    (the same update rule as the for-each version, other rounding)."""
    if kind not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {kind!r}")
    cls = torch.optim.AdamW if kind == "adamw" else torch.optim.Adam
    kwargs: dict[str, Any] = dict(lr=lr, weight_decay=weight_decay, betas=tuple(betas))
    if fused:
        try:
            return cls(params, fused=True, **kwargs)
        except (RuntimeError, ValueError):
            pass
    return cls(params, **kwargs)


def linear_epochs_factor(epoch: int, decay_factor: float, milestones: Sequence[int]) -> float:
    """robomimic's `linear` schedule (torch's `LinearLR` stepped per epoch): the LR multiplier
    after `epoch` epochs, from 1 down to `decay_factor` over `milestones[0]` epochs."""
    total = int(milestones[0]) if milestones else 0
    if total <= 0:
        return 1.0
    return 1.0 + (float(decay_factor) - 1.0) * min(int(epoch), total) / total


class BasePolicyModule(pl.LightningModule):
    """Lightning wrapper around a :class:`GuidablePolicy` (`self.policy`).

    Args:
        config: the policy's config (an instance of `config_class`, or a dict of its fields).
        policy: an already built policy; when None it is built in `configure_model()` from the
            data module's `shape_meta` and `stats`, or by :meth:`build`.
        lr, weight_decay, betas: AdamW (robomimic's bc_transformer template: 1e-4, 0.01).
        optimizer: "adamw" (default) or "adam" (L2 `weight_decay`; robomimic's default, kept by
            an imported robomimic checkpoint).
        lr_scheduler: None (constant), "constant_with_warmup", "linear", "cosine" (per gradient
            step, via diffusers' `get_scheduler`), "multistep" (per epoch at `lr_milestones`,
            times `lr_decay_factor`, robomimic's "multistep") or "linear_epochs" (per epoch, from
            1 to `lr_decay_factor` over `lr_milestones[0]` epochs: robomimic's "linear").
        lr_warmup_steps: warmup gradient steps for the diffusers schedules.
        epoch_every_n_steps: robomimic's epoch: this many gradient steps per epoch (robomimic's
            default 100), so `max_epochs` counts robomimic epochs. None: one pass over the data.
        init_from: warm start before training: our .ckpt, a robomimic `model_epoch_*.pth`, or
            `zoo:NAME`. Its normalization statistics come with it. Ignored by `--ckpt_path` resume
            (the resumed state overwrites it).
    """

    architecture: ClassVar[str] = ""
    config_class: ClassVar[type]

    def __init__(
        self,
        config: Any = None,
        *,
        policy: GuidablePolicy | None = None,
        lr: float = ADAMW_DEFAULTS["lr"],
        weight_decay: float = ADAMW_DEFAULTS["weight_decay"],
        betas: Sequence[float] = ADAMW_DEFAULTS["betas"],
        lr_scheduler: str | None = None,
        lr_warmup_steps: int = 0,
        lr_milestones: Sequence[int] = (),
        lr_decay_factor: float = 0.1,
        epoch_every_n_steps: int | None = 100,
        init_from: str | None = None,
        optimizer: str = "adamw",
    ) -> None:
        super().__init__()
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
        if lr_scheduler is not None and lr_scheduler not in LR_SCHEDULERS:
            raise ValueError(f"lr_scheduler must be None or one of {LR_SCHEDULERS}, got {lr_scheduler!r}")
        if epoch_every_n_steps is not None and epoch_every_n_steps <= 0:
            raise ValueError(f"epoch_every_n_steps must be a positive int or None, got {epoch_every_n_steps}")
        self.config = self.coerce_config(config)
        self.save_hyperparameters(ignore=["policy", "config"])
        # Plain dict in hparams: checkpoints must load with torch.load(weights_only=True).
        self.hparams["config"] = dataclasses.asdict(self.config)
        self.policy: GuidablePolicy | None = policy
        self.shape_meta: dict[str, Any] | None = None
        self.env_args: dict[str, Any] | None = None
        self.task_descriptions: list[str] = []
        self._wandb_run_id: str | None = None
        self._pending_rng: dict[str, Any] | None = None
        self._init_done = False
        # Where the weights came from when imported (e.g. {"format": "robomimic", "path", "epoch"}).
        self.source: dict[str, Any] | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def coerce_config(cls, config: Any) -> Any:
        """`config_class` instance from None (defaults), a dict, or an instance."""
        if config is None:
            return cls.config_class()
        if isinstance(config, cls.config_class):
            return config
        if isinstance(config, Mapping):
            return config_from_dict(cls.config_class, config)
        raise TypeError(f"config must be a {cls.config_class.__name__} or a dict, got {type(config).__name__}")

    def make_policy(self, shape_meta: dict[str, Any], normalizer: Normalizer) -> GuidablePolicy:
        """Build the policy for observations/actions described by `shape_meta`
        (``{"obs": {key: shape}, "action_dim": A}``). Subclasses implement this."""
        raise NotImplementedError

    def make_normalizer(self, shape_meta: dict[str, Any], stats: Any) -> Normalizer:
        """Normalizer from data statistics; modes come from the config when it has them."""
        return Normalizer.from_stats(
            stats,
            shape_meta,
            obs_mode=getattr(self.config, "obs_normalization", "gaussian"),
            action_mode=getattr(self.config, "action_normalization", "minmax"),
        )

    def build(
        self,
        shape_meta: Mapping[str, Any],
        stats: Any = None,
        *,
        normalizer: Normalizer | None = None,
        env_args: Mapping[str, Any] | None = None,
        task_descriptions: Sequence[str] | None = None,
    ) -> GuidablePolicy:
        """Build `self.policy` (no data module needed). Returns it."""
        self.shape_meta = shape_meta = plain_shape_meta(shape_meta)
        if normalizer is None:
            normalizer = self.make_normalizer(shape_meta, stats)
        self.policy = self.make_policy(shape_meta, normalizer)
        if env_args is not None:
            self.env_args = dict(env_args)
        if task_descriptions is not None:
            self.task_descriptions = list(task_descriptions)
        return self.policy

    def configure_model(self) -> None:
        if self.policy is None:
            dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
            if dm is None or getattr(dm, "shape_meta", None) is None:
                raise RuntimeError(
                    f"{type(self).__name__}: no policy given and no data module with `shape_meta` to build one "
                    "from; pass a datamodule to the Trainer or call .build(shape_meta, stats) first"
                )
            self.build(
                dm.shape_meta,
                getattr(dm, "stats", None),
                env_args=getattr(dm, "env_args", None),
                task_descriptions=getattr(dm, "task_descriptions", None),
            )
        if self.hparams.get("init_from") and not self._init_done:
            load_weights_into(self, self.hparams["init_from"])
            self._init_done = True

    # ------------------------------------------------------------------ epochs
    def setup(self, stage: str) -> None:
        if stage == "fit":
            define_epoch(self.trainer, self.hparams.get("epoch_every_n_steps"))

    def epoch_definition(self) -> dict[str, Any]:
        return epoch_definition(self.hparams.get("epoch_every_n_steps"))

    def epochs_trained(self) -> int:
        return epochs_trained(self._trainer, self.hparams.get("epoch_every_n_steps"))

    # ------------------------------------------------------------------ steps
    def _require_policy(self) -> GuidablePolicy:
        if self.policy is None:
            raise RuntimeError(f"{type(self).__name__}: the policy is not built yet (call build() or fit())")
        return self.policy

    def forward(self, obs: dict[str, torch.Tensor], guidance: torch.Tensor | None = None) -> torch.Tensor:
        """Raw obs {key: (B, T_o, *shape)} → raw actions (B, n_action_steps, A)."""
        return self._require_policy().act(obs, guidance=guidance)

    def _batch_size(self, batch: dict[str, Any]) -> int:
        return int(batch["actions"].shape[0])

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        out = self._require_policy().compute_loss(batch)
        bs = self._batch_size(batch)
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=bs)
        for k, v in out.items():
            if k != "loss" and torch.is_tensor(v) and v.numel() == 1:
                self.log(f"train/{k}", v, batch_size=bs)
        return out["loss"]

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        out = self._require_policy().compute_loss(batch)
        self.log("val/loss", out["loss"], prog_bar=True, sync_dist=True, batch_size=self._batch_size(batch))
        return out["loss"]

    # ------------------------------------------------------------------ optimization
    def trainable_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters the optimizer updates (those with requires_grad)."""
        return (p for p in self.parameters() if p.requires_grad)

    def configure_optimizers(self) -> Any:
        hp = self.hparams
        opt = adamw(list(self.trainable_parameters()), hp["lr"], hp["weight_decay"], hp["betas"], fused=True,
                    kind=hp.get("optimizer", "adamw"))
        name = hp.get("lr_scheduler")
        if name is None or name == "constant":
            return opt
        if name == "linear_epochs":
            decay, milestones = hp["lr_decay_factor"], list(hp["lr_milestones"])
            sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda e: linear_epochs_factor(e, decay, milestones))
            return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}
        if name == "multistep":
            sched = torch.optim.lr_scheduler.MultiStepLR(
                opt, milestones=list(hp["lr_milestones"]), gamma=hp["lr_decay_factor"]
            )
            return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}
        from diffusers.optimization import get_scheduler

        total = int(self.trainer.estimated_stepping_batches)
        sched = get_scheduler(name, opt, num_warmup_steps=hp["lr_warmup_steps"], num_training_steps=total)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # ------------------------------------------------------------------ checkpoints
    def wandb_run_id(self) -> str | None:
        if self._trainer is not None:
            for lg in self.trainer.loggers:
                if type(lg).__name__ == "WandbLogger":
                    return str(lg.version) if lg.version is not None else None
        return self._wandb_run_id

    def metadata(self) -> dict[str, Any]:
        """The ``checkpoint["guides_pl"]`` dict (JSON-able)."""
        policy = self._require_policy()
        return {
            "kind": BASE_POLICY_KIND,
            "format_version": FORMAT_VERSION,
            "architecture": self.architecture,
            "class_path": f"{type(self).__module__}.{type(self).__qualname__}",
            "config": dataclasses.asdict(self.config),
            "shape_meta": self.shape_meta,
            "normalization": policy.normalizer.to_dict() if hasattr(policy, "normalizer") else {},
            "env_args": self.env_args,
            "task_descriptions": list(self.task_descriptions),
            "epochs_trained": self.epochs_trained(),
            "global_step": int(self.trainer.global_step) if self._trainer is not None else 0,
            "epoch_definition": self.epoch_definition(),
            "wandb_run_id": self.wandb_run_id(),
            "source": self.source,
        }

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[METADATA_KEY] = self.metadata()
        checkpoint[RNG_KEY] = capture_training_rng(self._trainer)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        meta = checkpoint.get(METADATA_KEY) or {}
        self._wandb_run_id = meta.get("wandb_run_id")
        if self.shape_meta is None and meta.get("shape_meta"):
            self.shape_meta = meta["shape_meta"]
        if self.env_args is None:
            self.env_args = meta.get("env_args")
        if not self.task_descriptions:
            self.task_descriptions = list(meta.get("task_descriptions") or [])
        # Restore RNG when the next training epoch starts: sanity-check validation and other
        # setup between here and there would otherwise consume random numbers.
        self._pending_rng = checkpoint.get(RNG_KEY)

    def on_train_epoch_start(self) -> None:
        if self._pending_rng is not None:
            restore_training_rng(self._trainer, self._pending_rng)
            self._pending_rng = None

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        # A resume from a mid-epoch checkpoint starts no epoch (Lightning skips
        # on_train_epoch_start): the RNG is restored before its first step instead.
        if self._pending_rng is not None:
            restore_training_rng(self._trainer, self._pending_rng)
            self._pending_rng = None

    @classmethod
    def wrap(cls, policy: GuidablePolicy, metadata: Mapping[str, Any],
             hparams: Mapping[str, Any] | None = None) -> BasePolicyModule:
        """This module around an already loaded `policy` (shared, not copied), with a checkpoint's
        metadata block and training hyper-parameters (`guides_pl.policies.checkpoint.policy_module`):
        no data module, no second rebuild of the policy."""
        init_kwargs = {k: v for k, v in dict(hparams or {}).items()
                       if k in _init_arg_names(cls) and k not in ("config", "policy")}
        init_kwargs["init_from"] = None
        module = cls(config=metadata["config"], policy=policy, **init_kwargs)
        module.shape_meta = plain_shape_meta(metadata["shape_meta"])
        module.env_args = dict(metadata["env_args"]) if metadata.get("env_args") else None
        module.task_descriptions = list(metadata.get("task_descriptions") or [])
        module._wandb_run_id = metadata.get("wandb_run_id")
        module.source = metadata.get("source")
        return module


def _init_arg_names(cls: type) -> set[str]:
    import inspect

    names: set[str] = set()
    for klass in cls.__mro__:
        if klass is pl.LightningModule:
            break
        if "__init__" in vars(klass):
            names |= set(inspect.signature(klass.__init__).parameters) - {"self", "args", "kwargs"}
    return names
