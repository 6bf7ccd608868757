"""EMA of the policy weights with Diffusion Policy's warm-up schedule, as a Lightning callback.

Built on Lightning's `WeightAveraging` (itself `torch.optim.swa_utils.AveragedModel`), which
already does what checkpoints and resume need: during validation and after `fit` the module holds
the averaged weights; a checkpoint's `state_dict` holds the EMA weights (so anything that loads a
checkpoint for inference gets them), `current_model_state` the raw training weights and
`averaging_state` the update count, from which `--ckpt_path` resumes both exactly.

Decay schedule (Chi et al., after diffusers' `EMAModel` with `use_ema_warmup=True`):
`decay_k = clamp(1 - (1 + k / inv_gamma) ** -power, min_decay, max_decay)`, k = number of updates
already averaged. Early weights are forgotten fast; the average settles at `max_decay`.
"""

from __future__ import annotations

import warnings
from typing import Any

import torch
from lightning.pytorch.callbacks import WeightAveraging
from torch import Tensor


def ema_decay(k: int, power: float = 0.75, inv_gamma: float = 1.0, min_decay: float = 0.0, max_decay: float = 0.9999) -> float:
    """Decay used for the (k+1)-th EMA update, k ≥ 0 updates already averaged."""
    if k <= 0:
        return 0.0
    value = 1.0 - (1.0 + k / inv_gamma) ** -power
    return float(min(max(value, min_decay), max_decay))


class WarmupEMA:
    """`multi_avg_fn` for `AveragedModel`: foreach EMA update with the warm-up decay.

    Floating tensors are averaged; integer buffers (e.g. BatchNorm's `num_batches_tracked`) are
    copied from the current model.
    """

    def __init__(self, power: float = 0.75, inv_gamma: float = 1.0, min_decay: float = 0.0, max_decay: float = 0.9999) -> None:
        self.power, self.inv_gamma, self.min_decay, self.max_decay = power, inv_gamma, min_decay, max_decay

    def __call__(self, averaged: list[Tensor], current: list[Tensor], num_averaged: Tensor) -> None:
        if not averaged:
            return
        if not averaged[0].is_floating_point():
            torch._foreach_copy_(averaged, current)
            return
        decay = ema_decay(int(num_averaged), self.power, self.inv_gamma, self.min_decay, self.max_decay)
        # lerp(avg, cur, w) = avg + w (cur - avg) = decay * avg + (1 - decay) * cur
        torch._foreach_lerp_(averaged, current, 1.0 - decay)


class DiffusionEMA(WeightAveraging):
    """EMA callback for Diffusion Policy (returned by `DiffusionPolicyModule.configure_callbacks`).

    Args:
        power, inv_gamma, min_decay, max_decay: the warm-up schedule (see module docstring);
            paper defaults 0.75, 1.0, 0.0, 0.9999.
        update_after_step: optimizer steps before the first update (the EMA starts as a copy).
        update_every_n_steps: update period in optimizer steps.
        device: where the averaged copy lives (None: with the model).
    """

    def __init__(
        self,
        power: float = 0.75,
        inv_gamma: float = 1.0,
        min_decay: float = 0.0,
        max_decay: float = 0.9999,
        update_after_step: int = 0,
        update_every_n_steps: int = 1,
        device: torch.device | str | None = None,
    ) -> None:
        if not 0.0 <= min_decay <= max_decay < 1.0:
            raise ValueError(f"need 0 <= min_decay <= max_decay < 1, got min_decay={min_decay}, max_decay={max_decay}")
        if update_every_n_steps < 1:
            raise ValueError(f"update_every_n_steps must be >= 1, got {update_every_n_steps}")
        super().__init__(
            device=device,
            use_buffers=True,
            multi_avg_fn=WarmupEMA(power, inv_gamma, min_decay, max_decay),
        )
        self.update_after_step = update_after_step
        self.update_every_n_steps = update_every_n_steps

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        with warnings.catch_warnings():
            # Our configure_model only builds the policy lazily (no sharding): the warning is moot.
            warnings.filterwarnings("ignore", message=".*overrides the configure_model.*")
            super().setup(trainer, pl_module, stage)

    @property
    def state_key(self) -> str:
        # One EMA per module: a stable key keeps resume working if the schedule arguments change.
        return "DiffusionEMA"

    def should_update(self, step_idx: int | None = None, epoch_idx: int | None = None) -> bool:
        if step_idx is None:
            return False
        return step_idx >= self.update_after_step and step_idx % self.update_every_n_steps == 0

    @property
    def averaged_module(self) -> Any:
        """The averaged LightningModule copy (None before `fit` starts)."""
        return None if self._average_model is None else self._average_model.module
