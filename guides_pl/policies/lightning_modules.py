"""The Lightning side of each base policy: `BCTransformerModule`, `DiffusionPolicyModule`.

Kept apart from the policies themselves (`modeling_bc_transformer.py`, `modeling_diffusion.py`,
torch only) so that rollout workers build a policy for inference without importing Lightning
(`guides_pl.policies.checkpoint.load_policy`). Each is registered with its policy and config in
`guides_pl.policies.registry`; checkpoints that name the old paths in the modeling modules read
as these (`registry.current_class_path`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import lightning.pytorch as pl

from guides_pl.policies.configuration_bc_transformer import BCTransformerConfig
from guides_pl.policies.configuration_diffusion import DiffusionConfig
from guides_pl.policies.ema import DiffusionEMA
from guides_pl.policies.guidable import GuidablePolicy
from guides_pl.policies.modeling_bc_transformer import BCTransformerPolicy
from guides_pl.policies.modeling_diffusion import DiffusionPolicy
from guides_pl.policies.module import ADAMW_DEFAULTS, BasePolicyModule
from guides_pl.policies.normalizer import Normalizer


class BCTransformerModule(BasePolicyModule):
    """LightningModule for the BC-Transformer (see :class:`BasePolicyModule` for the training
    arguments; `config` is a :class:`BCTransformerConfig` or a dict of its fields)."""

    architecture: ClassVar[str] = "bc_transformer"
    config_class: ClassVar[type] = BCTransformerConfig

    def __init__(
        self,
        config: BCTransformerConfig | None = None,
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
        super().__init__(
            config,
            policy=policy,
            lr=lr,
            weight_decay=weight_decay,
            betas=betas,
            lr_scheduler=lr_scheduler,
            lr_warmup_steps=lr_warmup_steps,
            lr_milestones=lr_milestones,
            lr_decay_factor=lr_decay_factor,
            epoch_every_n_steps=epoch_every_n_steps,
            init_from=init_from,
            optimizer=optimizer,
        )

    def make_policy(self, shape_meta: dict[str, Any], normalizer: Normalizer) -> BCTransformerPolicy:
        return BCTransformerPolicy(self.config, shape_meta, normalizer)


class DiffusionPolicyModule(BasePolicyModule):
    """LightningModule for Diffusion Policy; `.policy` is the `DiffusionPolicy`.

    Optimizer defaults are the paper's (AdamW lr 1e-4, weight decay 1e-6, betas (0.95, 0.999),
    cosine schedule with 500 warm-up steps). With `ema=True` (default) a `DiffusionEMA` callback
    is attached: validation, the end of `fit` and every checkpoint's `state_dict` use the EMA
    weights; the raw weights and the EMA step count ride along for exact `--ckpt_path` resume.

    Args:
        config: `DiffusionConfig` (or a dict of its fields); None: the paper's full size.
        ema, ema_power, ema_max_decay, ema_update_after_step: the EMA (see `guides_pl.policies.ema`).
        Others: see `BasePolicyModule`.
    """

    architecture: ClassVar[str] = "diffusion_policy"
    config_class: ClassVar[type] = DiffusionConfig

    def __init__(
        self,
        config: DiffusionConfig | None = None,
        *,
        policy: GuidablePolicy | None = None,
        lr: float = 1e-4,
        weight_decay: float = 1e-6,
        betas: Sequence[float] = (0.95, 0.999),
        lr_scheduler: str | None = "cosine",
        lr_warmup_steps: int = 500,
        lr_milestones: Sequence[int] = (),
        lr_decay_factor: float = 0.1,
        epoch_every_n_steps: int | None = 100,
        init_from: str | None = None,
        optimizer: str = "adamw",
        ema: bool = True,
        ema_power: float = 0.75,
        ema_max_decay: float = 0.9999,
        ema_update_after_step: int = 0,
    ) -> None:
        super().__init__(
            config,
            policy=policy,
            lr=lr,
            weight_decay=weight_decay,
            betas=betas,
            lr_scheduler=lr_scheduler,
            lr_warmup_steps=lr_warmup_steps,
            lr_milestones=lr_milestones,
            lr_decay_factor=lr_decay_factor,
            epoch_every_n_steps=epoch_every_n_steps,
            init_from=init_from,
            optimizer=optimizer,
        )

    def make_policy(self, shape_meta: dict[str, Any], normalizer: Normalizer) -> DiffusionPolicy:
        return DiffusionPolicy(self.config, shape_meta, normalizer=normalizer)

    def configure_callbacks(self) -> list[pl.Callback]:
        hp = self.hparams
        if not hp.get("ema", True):
            return []
        return [DiffusionEMA(power=hp["ema_power"], max_decay=hp["ema_max_decay"],
                             update_after_step=hp["ema_update_after_step"])]

    def metadata(self) -> dict[str, Any]:
        meta = super().metadata()
        # Which weights `state_dict` holds: inference tools need not know about the callback.
        meta["state_dict_weights"] = "ema" if self.hparams.get("ema", True) else "raw"
        return meta
