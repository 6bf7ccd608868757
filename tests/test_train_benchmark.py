"""benchmarks/train_throughput.py on a file with a camera (the quickstart's kind: 32x32 agentview):
robomimic's peer reads the low-dim keys ours reads, as its train.py would with that obs config,
and samples/s count the samples each step really held."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2)


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        yield importlib.import_module("train_throughput"), importlib.import_module("robomimic_peer")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_peer_on_an_image_file_reads_our_obs_keys(bench, lift_hdf5_images: Path) -> None:
    tt, peer = bench
    import h5py

    with h5py.File(lift_hdf5_images) as f:
        assert "agentview_image" in f["data/demo_0/obs"]  # the case: a camera in the file
    algo, rm_loader, _, _, ours_loader = tt._both_trainers(lift_hdf5_images, TINY, 8)
    config = peer.bc_transformer_config(lift_hdf5_images, TINY, 8, tt.LOW_DIM)
    assert list(config.observation.modalities.obs.rgb) == [] and sorted(config.all_obs_keys) == sorted(tt.LOW_DIM)
    assert config.train.frame_stack == TINY["context_length"] and config.train.seq_length == 1
    rm, ours = next(iter(rm_loader)), next(iter(ours_loader))
    assert sorted(rm["obs"]) == sorted(ours["obs"]) == sorted(tt.LOW_DIM)
    for k in tt.LOW_DIM:
        assert tuple(rm["obs"][k].shape) == tuple(ours["obs"][k].shape) == (8, TINY["context_length"], rm["obs"][k].shape[-1])
    # the model robomimic builds sees the low-dim keys only (no visual core for the camera)
    assert sorted(algo.obs_key_shapes) == sorted(tt.LOW_DIM)


def test_interleaved_counts_the_samples_each_step_held(bench, lift_hdf5_images: Path) -> None:
    tt, _ = bench
    import h5py

    with h5py.File(lift_hdf5_images) as f:
        train = [d.decode() for d in f["mask/train"][()]]
        windows = sum(int(f[f"data/{d}"].attrs["num_samples"]) for d in train)
    batch = windows - 1  # our plain loader: one full batch and one of 1 sample per pass; robomimic drops that one
    r = tt.interleaved(lift_hdf5_images, TINY, batch, steps=5)  # odd: the median is one step's
    assert r["robomimic_samples_per_s"] == pytest.approx(batch / r["robomimic"], rel=1e-6)
    # ours alternates `batch` and 1 sample: counting `batch` per step would overstate it
    assert r["ours_samples_per_s"] < batch / r["ours"] * 1.0001
    with pytest.raises(ValueError, match=f"{lift_hdf5_images.name}: robomimic: no batch of {windows + 1}"):
        tt.interleaved(lift_hdf5_images, TINY, windows + 1, steps=1)
