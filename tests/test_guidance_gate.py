"""The similarity gate on real rendered Lift frames: query rate, thresholds, CLIP and φ backends."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from guides_pl.guidance.gate import ClipImageFeatures, SimilarityGate, build_gate


@pytest.fixture(scope="module")
def frames(lift_hdf5_images: Path) -> np.ndarray:
    with h5py.File(lift_hdf5_images, "r") as f:
        return np.asarray(f["data/demo_0/obs/agentview_image"][()])


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory: pytest.TempPathFactory) -> str:
    # A randomly initialised CLIP saved locally: the real CLIPModel code path, offline.
    from transformers import CLIPConfig, CLIPModel

    torch.manual_seed(0)
    cfg = CLIPConfig(
        text_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2,
                     "vocab_size": 99},
        vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2,
                       "image_size": 32, "patch_size": 8},
        projection_dim=16,
    )
    path = tmp_path_factory.mktemp("clip") / "tiny-clip"
    CLIPModel(cfg).save_pretrained(path)
    return str(path)


def _run(gate: SimilarityGate, feats: list[torch.Tensor]) -> list[bool]:
    gate.reset()
    gate.reset_counts()
    return [gate.step(f) for f in feats]


def test_query_rate_matches_the_similarities(frames: np.ndarray, tiny_clip: str) -> None:
    gate = build_gate(0.95, backend="clip", clip_model=tiny_clip)
    assert gate.backend == "clip"
    feats = [gate.features(fr)[0] for fr in frames]
    assert feats[0].shape == (16,)
    sims = [float(torch.nn.functional.cosine_similarity(a, b, dim=0)) for a, b in zip(feats[1:], feats[:-1], strict=True)]
    for tau in (0.9, 0.99, 0.999, 0.9999):
        queries = _run(SimilarityGate(tau), feats)
        assert queries[0]  # the first frame always queries
        assert queries[1:] == [s <= tau for s in sims]
        assert SimilarityGate(tau).query_rate == 0.0
    rates = []
    for tau in (0.9, 0.99, 0.999, 0.9999, 1.0):
        g = SimilarityGate(tau)
        _run(g, feats)
        rates.append(g.query_rate)
    assert rates == sorted(rates) and rates[-1] == 1.0  # higher τ_sim: more queries; τ=1 queries always
    low = SimilarityGate(-1.0)
    _run(low, feats)
    assert low.n_queries == 1 and low.query_rate == pytest.approx(1 / len(frames))
    assert low.stats()["gate/n_steps"] == len(frames)


def test_a_still_scene_reuses_and_a_cut_queries(frames: np.ndarray, tiny_clip: str) -> None:
    clip = ClipImageFeatures(tiny_clip)
    still = [clip(frames[0])[0]] * 5
    gate = SimilarityGate(0.95)
    assert _run(gate, still) == [True, False, False, False, False]
    # A different scene (a frame from the end of the demo, upside down) opens the gate.
    cut = clip(frames[-1][::-1].copy())[0]
    assert gate.step(cut) == (float(torch.nn.functional.cosine_similarity(cut, still[0], dim=0)) <= 0.95)


def test_auto_falls_back_to_phi_and_clip_errors_are_clear(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="clip_model"):
        build_gate(backend="clip")
    with pytest.raises(ValueError, match="no-clip-here"):
        build_gate(backend="clip", clip_model=str(tmp_path / "no-clip-here"))
    with pytest.raises(ValueError, match="policy"):
        build_gate(backend="auto", clip_model=str(tmp_path / "no-clip-here"))
    with pytest.raises(ValueError, match="backend"):
        build_gate(backend="pixels")


def test_last_query_reference_catches_slow_drift() -> None:
    """A smooth drift never drops consecutive-frame similarity below τ_sim; comparing with the
    frame of the last query does, once the scene has moved far enough."""
    import torch

    from guides_pl.guidance.gate import SimilarityGate

    angles = torch.linspace(0, 1.5, 100)  # features rotate slowly: cos between neighbours ≈ 0.9999
    frames = [torch.stack([torch.cos(a), torch.sin(a)]) for a in angles]
    prev = SimilarityGate(tau_sim=0.95, reference="previous")
    drift = SimilarityGate(tau_sim=0.95, reference="last_query")
    assert sum(prev.step(f) for f in frames) == 1  # only the first step
    n = sum(drift.step(f) for f in frames)
    assert 3 <= n <= 6  # every ~0.32 rad (cos 0.95) of drift: 1.5 rad -> first + 4
