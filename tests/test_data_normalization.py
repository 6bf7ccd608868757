"""NormalizationStats: statistics, round trips through JSON and torch.save(weights_only)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch

from guides_pl.data import NormalizationStats


@pytest.fixture
def stats() -> NormalizationStats:
    rng = np.random.default_rng(0)
    obs = {"robot0_eef_pos": rng.normal(2.0, 3.0, size=(500, 3)), "gripper": np.ones((500, 2))}
    return NormalizationStats.compute(obs, rng.uniform(-1, 0.5, size=(500, 7)))


def test_compute_matches_numpy(stats: NormalizationStats) -> None:
    rng = np.random.default_rng(0)
    pos = rng.normal(2.0, 3.0, size=(500, 3))
    np.testing.assert_allclose(stats["robot0_eef_pos"].mean, pos.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats["robot0_eef_pos"].std, pos.std(0), rtol=1e-6)
    assert stats.actions.min.shape == (7,) and stats.num_frames == 500
    with pytest.raises(KeyError, match="object"):
        stats["object"]


def test_json_and_weights_only_round_trip(stats: NormalizationStats) -> None:
    d = json.loads(json.dumps(stats.to_dict()))
    assert NormalizationStats.from_dict(d) == stats
    buf = io.BytesIO()
    torch.save({"stats": stats.to_dict()}, buf)
    buf.seek(0)
    assert NormalizationStats.from_dict(torch.load(buf, weights_only=True)["stats"]) == stats


@pytest.mark.parametrize("mode", ["mean_std", "min_max"])
def test_normalize_inverts_for_numpy_and_torch(stats: NormalizationStats, mode: str) -> None:
    x = np.random.default_rng(1).uniform(-1, 0.5, size=(4, 5, 7)).astype(np.float32)
    y = stats.normalize("actions", x, mode)
    np.testing.assert_allclose(stats.unnormalize("actions", y, mode), x, atol=1e-5)
    yt = stats.normalize("actions", torch.from_numpy(x), mode)
    assert isinstance(yt, torch.Tensor) and yt.dtype == torch.float32
    np.testing.assert_allclose(yt.numpy(), y, atol=1e-6)
    if mode == "min_max":
        assert y.min() >= -1.0 - 1e-5 and y.max() <= 1.0 + 1e-5
    # A constant key (std 0) normalizes to finite values instead of dividing by zero.
    assert np.isfinite(stats.normalize("gripper", np.ones((2, 2), np.float32), mode)).all()


def test_from_dict_rejects_incomplete() -> None:
    with pytest.raises(ValueError, match="actions"):
        NormalizationStats.from_dict({"obs": {}})
