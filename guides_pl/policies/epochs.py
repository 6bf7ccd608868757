"""robomimic's definition of an epoch: `epoch_every_n_steps` gradient steps, not one data pass.

robomimic's `TrainUtils.run_epoch` draws `epoch_every_n_steps` batches from a fresh iterator
over the training set and starts the iterator again whenever it runs out. We reproduce that
without touching the data module: the training DataLoader is rebuilt around a
:class:`StepsPerEpochSampler`, which repeats the loader's own sampler (a fresh random
permutation per pass for a shuffling loader) until an epoch's worth of indices is drawn. The
sampler has a length, so Lightning's progress bar, `max_epochs` and DDP sampler wrapping
(`DistributedSamplerWrapper`, which splits these indices across ranks) all work unchanged.
"""

from __future__ import annotations

from collections.abc import Iterator, Sized
from typing import Any

import torch
from torch.utils.data import DataLoader, Sampler


class StepsPerEpochSampler(Sampler[int]):
    """Cycle `base` (any sampler) until `num_samples` indices have been yielded.

    Args:
        base: the loader's sampler, iterated again on exhaustion. A `RandomSampler` gives a new
            permutation each pass, exactly like robomimic re-creating its iterator. A sampler
            with `set_epoch` (seeded by epoch, like `DistributedSampler` or the data module's
            `EpochSampler`) gets a distinct pass number for every pass of every epoch, so the
            order depends only on (seed, epoch): resume needs no sampler state.
        num_samples: indices per epoch = steps × batch size × world size.
    """

    def __init__(self, base: Sampler[int] | Sized, num_samples: int) -> None:
        if num_samples <= 0:
            raise ValueError(f"num_samples must be positive, got {num_samples}")
        if len(base) == 0:  # type: ignore[arg-type]
            raise ValueError("cannot draw an epoch of gradient steps from an empty training set")
        self.base = base
        self.num_samples = int(num_samples)
        self.epoch = 0

    @property
    def passes_per_epoch(self) -> int:
        n = len(self.base)  # type: ignore[arg-type]
        return -(-self.num_samples // n)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __iter__(self) -> Iterator[int]:
        count, p = 0, 0
        seeded = callable(getattr(self.base, "set_epoch", None))
        while count < self.num_samples:
            if seeded:
                self.base.set_epoch(self.epoch * self.passes_per_epoch + p)  # type: ignore[attr-defined]
            p += 1
            for idx in self.base:  # type: ignore[attr-defined]
                yield idx
                count += 1
                if count >= self.num_samples:
                    return

    def __len__(self) -> int:
        return self.num_samples


def steps_per_epoch_loader(loader: DataLoader, steps: int, world_size: int = 1) -> DataLoader:
    """A copy of `loader` whose epoch is exactly `steps` batches per process.

    Iterable-style datasets or loaders with a custom `batch_sampler` are returned unchanged
    (their epoch cannot be redefined from outside); callers warn in that case.
    """
    if not isinstance(loader, DataLoader) or loader.batch_size is None:
        return loader
    if isinstance(loader.sampler, StepsPerEpochSampler):
        return loader
    sampler = StepsPerEpochSampler(loader.sampler, steps * loader.batch_size * world_size)
    kwargs: dict[str, Any] = dict(
        batch_size=loader.batch_size,
        sampler=sampler,
        num_workers=loader.num_workers,
        collate_fn=loader.collate_fn,
        pin_memory=loader.pin_memory,
        drop_last=False,
        timeout=loader.timeout,
        worker_init_fn=loader.worker_init_fn,
        # An own generator (checkpointed by BasePolicyModule): creating the iterator then draws
        # its worker seed from here, not from the global RNG, whichever point Lightning creates
        # it at on resume.
        generator=loader.generator if loader.generator is not None else torch.Generator().manual_seed(torch.initial_seed()),
        persistent_workers=loader.persistent_workers,
    )
    if loader.num_workers > 0:
        kwargs["prefetch_factor"] = loader.prefetch_factor
        kwargs["multiprocessing_context"] = loader.multiprocessing_context
    return DataLoader(loader.dataset, **kwargs)


def find_steps_samplers(loaders: Any) -> list[StepsPerEpochSampler]:
    """Our samplers inside (possibly nested) loaders, including inside Lightning's
    `DistributedSamplerWrapper` (which does not forward `set_epoch`)."""
    if isinstance(loaders, dict):
        return [s for v in loaders.values() for s in find_steps_samplers(v)]
    if isinstance(loaders, list | tuple):
        return [s for v in loaders for s in find_steps_samplers(v)]
    found = []
    sampler = getattr(loaders, "sampler", None)
    for cand in (
        sampler,
        getattr(getattr(sampler, "dataset", None), "_sampler", None),
        getattr(getattr(loaders, "batch_sampler", None), "sampler", None),
    ):
        if isinstance(cand, StepsPerEpochSampler) and all(cand is not f for f in found):
            found.append(cand)
    return found
