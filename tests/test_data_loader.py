"""EpochSampler / ResumableDataLoader: order from (seed, epoch), mid-epoch state round trip."""

from __future__ import annotations

import torch

from guides_pl.data.loader import EpochSampler, ResumableDataLoader


def test_epoch_sampler_order_depends_on_seed_and_epoch_only() -> None:
    a, b = EpochSampler(50, seed=3), EpochSampler(50, seed=3)
    assert list(a) == list(b) and sorted(a) == list(range(50))
    a.set_epoch(1)
    assert list(a) != list(b)
    assert list(EpochSampler(5, shuffle=False)) == [0, 1, 2, 3, 4]


def test_resumable_loader_skips_consumed_batches() -> None:
    data = torch.arange(23)
    full = ResumableDataLoader(data, batch_size=4, shuffle=True, seed=1)
    full.sampler.set_epoch(2)
    batches = list(full)
    assert full.state_dict() == {"epoch": 2, "batches_done": 6}

    partial = ResumableDataLoader(data, batch_size=4, shuffle=True, seed=1)
    partial.sampler.set_epoch(2)
    it = iter(partial)
    next(it), next(it)
    state = partial.state_dict()
    assert state == {"epoch": 2, "batches_done": 2}

    resumed = ResumableDataLoader(data, batch_size=4, shuffle=True, seed=1)
    resumed.load_state_dict(state)
    rest = list(resumed)
    assert [b.tolist() for b in rest] == [b.tolist() for b in batches[2:]]
    assert resumed.state_dict()["batches_done"] == 6
    # After a finished epoch the next pass is a whole epoch again.
    resumed.load_state_dict(resumed.state_dict())
    assert len(list(resumed)) == 6


def test_ddp_rewrap_keeps_epoch_shuffle_and_disjoint_ranks() -> None:
    """Lightning re-creates the loader around a DistributedSamplerWrapper under DDP."""
    from lightning.fabric.utilities.data import _replace_dunder_methods
    from lightning.fabric.utilities.distributed import DistributedSamplerWrapper
    from lightning.pytorch.utilities.data import _update_dataloader
    from torch.utils.data import DataLoader

    with _replace_dunder_methods(DataLoader, "dataset"):
        loader = ResumableDataLoader(torch.arange(20), batch_size=4, shuffle=True, seed=1)
    seen = {}
    for rank in (0, 1):
        ddp = _update_dataloader(loader, DistributedSamplerWrapper(loader.sampler, num_replicas=2, rank=rank,
                                                                   shuffle=False))
        for epoch in (0, 1):
            ddp.sampler.set_epoch(epoch)
            seen[rank, epoch] = torch.cat(list(ddp)).tolist()
    for epoch in (0, 1):
        assert sorted(seen[0, epoch] + seen[1, epoch]) == list(range(20))
    assert seen[0, 0] != seen[0, 1]
    assert ddp.state_dict() == {}  # mid-epoch resume is not offered under DDP
