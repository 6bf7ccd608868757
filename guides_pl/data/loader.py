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
    """`DataLoader` over an `EpochSampler` that counts the batches it has handed out this epoch.

    Under DDP Lightning re-creates it with its `DistributedSamplerWrapper` around our sampler;
    the epoch is then passed through, and mid-epoch resume falls back to restarting the epoch.
    """

    def __init__(
        self,
        dataset: Any,
        *,
        batch_size: int,
        shuffle: bool = False,
        seed: int = 0,
        sampler: Sampler | None = None,
        **kwargs: Any,
    ) -> None:
        sampler = EpochSampler(len(dataset), shuffle, seed) if sampler is None else sampler
        super().__init__(dataset, batch_size=batch_size, sampler=sampler, **kwargs)
        self._batches_done = 0

    def _epoch_sampler(self) -> EpochSampler | None:
        if isinstance(self.sampler, EpochSampler):
            return self.sampler
        inner = getattr(getattr(self.sampler, "dataset", None), "_sampler", None)  # Lightning's wrapper
        if isinstance(inner, EpochSampler):
            inner.set_epoch(getattr(self.sampler, "epoch", inner.epoch))
            return inner
        return None

    def __iter__(self) -> Iterator[Any]:
        sampler = self._epoch_sampler()
        resumable = sampler is self.sampler and sampler is not None
        self._batches_done = sampler.skip // self.batch_size if resumable and self.batch_size else 0
        for batch in super().__iter__():
            self._batches_done += 1
            yield batch

    def state_dict(self) -> dict[str, int]:
        sampler = self._epoch_sampler()
        if sampler is None or sampler is not self.sampler:
            return {}
        return {"epoch": sampler.epoch, "batches_done": self._batches_done}

    def load_state_dict(self, state_dict: dict[str, int]) -> None:
        sampler = self._epoch_sampler()
        if not state_dict or sampler is None or sampler is not self.sampler:
            return
        sampler.set_epoch(state_dict["epoch"])
        done, size = int(state_dict["batches_done"]), self.batch_size or 1
        # A finished epoch starts the next one from its beginning.
        sampler.skip = 0 if done * size >= len(sampler) else done * size
        self._batches_done = done
