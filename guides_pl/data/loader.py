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

    With `num_samples`, an epoch is that many indices instead of one pass (robomimic's
    `epoch_every_n_steps` × batch size): passes are drawn one after another, each a fresh
    permutation, as robomimic's `run_epoch` restarts its exhausted loader iterator, and every
    epoch starts a fresh pass. Pass p of epoch e is the permutation of (seed, e · P + p), P the
    passes per epoch, so the order still depends only on (seed, epoch).
    """

    def __init__(self, n: int, shuffle: bool = True, seed: int = 0, num_samples: int | None = None) -> None:
        if num_samples is not None:
            if num_samples <= 0:
                raise ValueError(f"num_samples must be positive, got {num_samples}")
            if n == 0:
                raise ValueError("cannot draw an epoch of gradient steps from an empty training set")
        self.n, self.shuffle, self.seed = n, shuffle, seed
        self.num_samples = None if num_samples is None else int(num_samples)
        self.epoch = 0
        self.skip = 0  # indices to drop from the start of the next pass (mid-epoch resume)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n if self.num_samples is None else self.num_samples

    def _pass(self, number: int) -> np.ndarray:
        return np.random.default_rng([self.seed, number]).permutation(self.n) if self.shuffle else np.arange(self.n)

    def __iter__(self) -> Iterator[int]:
        if self.num_samples is None:
            order = self._pass(self.epoch)
        else:
            passes = -(-self.num_samples // self.n)
            order = np.concatenate([self._pass(self.epoch * passes + p) for p in range(passes)])[: self.num_samples]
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
