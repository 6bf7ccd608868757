"""A DataLoader whose order depends only on (seed, epoch) and that resumes mid-epoch.

Lightning saves `state_dict()` of a stateful train loader into the checkpoint ("loops" ->
"combined_loader") and restores it on `fit(ckpt_path=...)`, so a run killed mid-epoch resumes
with exactly the batches it would have seen next: the basis of bit-exact kill-and-resume.
Skipped batches are skipped as indices, without loading their data.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from torch.utils.data import DataLoader, Sampler


class EpochSampler(Sampler[int]):
    """A permutation of range(n) drawn from (seed, epoch) (identity when `shuffle` is False).

    Lightning calls `set_epoch` at the start of every epoch (as for DistributedSampler).
    """

    def __init__(self, n: int, shuffle: bool = True, seed: int = 0) -> None:
        self.n, self.shuffle, self.seed = n, shuffle, seed
        self.epoch = 0
        self.skip = 0  # indices to drop from the start of the next pass (mid-epoch resume)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n

    def __iter__(self) -> Iterator[int]:
        order = np.random.default_rng([self.seed, self.epoch]).permutation(self.n) if self.shuffle else np.arange(self.n)
        skip, self.skip = self.skip, 0
        return iter(order[skip:].tolist())


class ResumableDataLoader(DataLoader):
    """`DataLoader` over an `EpochSampler` that counts the batches it has handed out this epoch."""

    def __init__(self, dataset: Any, *, batch_size: int, shuffle: bool = False, seed: int = 0, **kwargs: Any) -> None:
        super().__init__(dataset, batch_size=batch_size, sampler=EpochSampler(len(dataset), shuffle, seed), **kwargs)
        self._batches_done = 0

    def __iter__(self) -> Iterator[Any]:
        sampler: EpochSampler = self.sampler  # type: ignore[assignment]
        self._batches_done = sampler.skip // self.batch_size if self.batch_size else 0
        for batch in super().__iter__():
            self._batches_done += 1
            yield batch

    def state_dict(self) -> dict[str, int]:
        return {"epoch": self.sampler.epoch, "batches_done": self._batches_done}  # type: ignore[attr-defined]

    def load_state_dict(self, state_dict: dict[str, int]) -> None:
        sampler: EpochSampler = self.sampler  # type: ignore[assignment]
        sampler.set_epoch(state_dict["epoch"])
        done = int(state_dict["batches_done"])
        # A finished epoch starts the next one from its beginning.
        sampler.skip = 0 if done * (self.batch_size or 1) >= len(sampler) else done * (self.batch_size or 1)
        self._batches_done = done
