"""Success-rate statistics: a DDP-correct torchmetrics `Metric` and the Wilson score interval.

Each rank of a distributed run rolls out its own share of the episodes; the metric sums
successes and episode counts across ranks (`dist_reduce_fx="sum"`) before dividing, so the rate
is the pooled rate over all episodes, not a mean of per-rank rates.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torchmetrics import Metric

from guides_pl.stats import Z_95, wilson_interval

__all__ = ["SuccessRate", "Z_95", "wilson_interval"]


class SuccessRate(Metric):
    """Fraction of successful episodes, pooled over all processes.

    `update(success)` takes a bool / 0-1 tensor of any shape (one entry per episode).
    `compute()` returns the rate (NaN before any update); `interval()` the Wilson 95% interval
    of the synced counts.
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    successes: Tensor
    total: Tensor

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("successes", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, success: Tensor | Sequence[bool] | bool) -> None:
        success = torch.as_tensor(success, device=self.successes.device).reshape(-1)
        if success.dtype.is_floating_point and not torch.all((success == 0) | (success == 1)):
            raise ValueError("SuccessRate.update expects booleans or 0/1 values")
        self.successes += success.to(torch.long).sum()
        self.total += success.numel()

    def compute(self) -> Tensor:
        if self.total == 0:
            return torch.tensor(float("nan"))
        return self.successes.to(torch.float32) / self.total.to(torch.float32)

    def counts(self) -> tuple[int, int]:
        """(successes, episodes), summed over all processes."""
        with self.sync_context(should_sync=self._to_sync):
            return int(self.successes), int(self.total)

    def interval(self, z: float = Z_95) -> tuple[float, float]:
        """Wilson interval of the pooled counts (a collective call under DDP, like `compute`)."""
        return wilson_interval(*self.counts(), z=z)
