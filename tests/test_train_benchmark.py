"""benchmarks/train_throughput.py. On a file with a camera (the quickstart's kind: 32x32 agentview):
robomimic's peer reads the low-dim keys ours reads, as its train.py would with that obs config,
and samples/s count the samples each step really held. The training line times both loops in
alternating blocks (ABBA), paired for its ratio."""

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


def test_the_training_line_times_both_loops_in_alternating_paired_blocks(bench, lift_hdf5: Path) -> None:
    tt, _ = bench
    import statistics

    from interleave import check_alternation, schedule, summarize

    blocks, first_s = tt.interleaved_blocks(lift_hdf5, TINY, 8, warmup=1, block_steps=2, pairs=3, device="cpu")
    # ABBA: the record alternates, each block starts after the one before it ended (no block of one
    # loop holds the other's time), and each pair's two blocks are adjacent
    assert [b["side"] for b in blocks] == ["ours", "robomimic", "robomimic", "ours", "ours", "robomimic"]
    assert all(b["start"] >= a["start"] + a["seconds"] for a, b in zip(blocks, blocks[1:], strict=False))
    assert all(b["steps"] == 2 and b["seconds"] > 0 for b in blocks) and first_s > 0
    assert all(b["samples"] == 16 for b in blocks if b["side"] == "robomimic")  # drop_last: full batches
    assert all(0 < b["samples"] <= 16 for b in blocks if b["side"] == "ours")
    s = summarize(blocks)
    sps = {side: [b["samples"] / b["seconds"] for b in blocks if b["side"] == side] for side in ("ours", "robomimic")}
    def rate(pair: list[dict], side: str) -> float:
        (b,) = [b for b in pair if b["side"] == side]
        return b["samples"] / b["seconds"]

    by_pair = [rate(p, "ours") / rate(p, "robomimic") for p in (blocks[0:2], blocks[2:4], blocks[4:6])]
    assert s["pair_ratios"] == pytest.approx(by_pair)
    assert (s["ratio_min"], s["ratio_max"]) == (min(by_pair), max(by_pair))
    assert s["ratio"] == pytest.approx(statistics.median(sps["ours"]) / statistics.median(sps["robomimic"]))
    # a record out of order, or with overlapping blocks, is refused
    with pytest.raises(AssertionError, match="not as"):
        check_alternation([blocks[1], blocks[0], *blocks[2:]], 3)
    with pytest.raises(AssertionError, match="before the"):
        check_alternation([blocks[0], {**blocks[1], "start": blocks[0]["start"]}, *blocks[2:]], 3)
    assert schedule(4) == ["ours", "robomimic", "robomimic", "ours"] * 2


def test_the_training_table_says_it_is_interleaved(bench, lift_hdf5: Path, capsys: pytest.CaptureFixture) -> None:
    tt, _ = bench
    import json

    args = ["--data", str(lift_hdf5), "--presets", "cpu", "--batch-size", "8", "--steps", "1", "--pairs", "2",
            "--warmup", "1", "--threads", "1", "--quick"]  # given values win over --quick's
    assert tt.main(args) == 0
    out = capsys.readouterr().out
    assert "INTERLEAVED: 2 pairs of 1-step blocks" in out and "1 warm-up steps each" in out
    results = [json.loads(line[len("RESULT "):]) for line in out.splitlines() if line.startswith("RESULT ")]
    assert len(results) == 1 and results[0]["figure"].startswith("training, BC-T cpu preset, interleaved (2 pairs x 1")
    ours, peer = (float(s.replace(",", "")) for s in (results[0]["ours"].split()[0], results[0]["peer"].split()[-1]))
    assert results[0]["ratio"] == pytest.approx(ours / peer, rel=0.02)  # the ratio of the two medians shown
