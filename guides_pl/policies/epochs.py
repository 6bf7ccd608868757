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

from torch.utils.data import DataLoader, Sampler


class StepsPerEpochSampler(Sampler[int]):
    """Cycle `base` (any sampler) until `num_samples` indices have been yielded.

    Args:
        base: the loader's sampler; iterated again on exhaustion, so a `RandomSampler` gives a
            new permutation each pass, exactly like robomimic re-creating its iterator.
        num_samples: indices per epoch = steps × batch size × world size.
    """

    def __init__(self, base: Sampler[int] | Sized, num_samples: int) -> None:
        if num_samples <= 0:
            raise ValueError(f"num_samples must be positive, got {num_samples}")
        if len(base) == 0:  # type: ignore[arg-type]
            raise ValueError("cannot draw an epoch of gradient steps from an empty training set")
        self.base = base
        self.num_samples = int(num_samples)

    def __iter__(self) -> Iterator[int]:
        count = 0
        while count < self.num_samples:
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
        generator=loader.generator,
        persistent_workers=loader.persistent_workers,
    )
    if loader.num_workers > 0:
        kwargs["prefetch_factor"] = loader.prefetch_factor
        kwargs["multiprocessing_context"] = loader.multiprocessing_context
    return DataLoader(loader.dataset, **kwargs)


def is_steps_loader(loader: Any) -> bool:
    return isinstance(loader, DataLoader) and isinstance(loader.sampler, StepsPerEpochSampler)
