"""The Normalizer the policies carry: statistics from the data module, buffers in the checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from guides_pl.data.normalization import NormalizationStats
from guides_pl.policies.normalizer import Normalizer

SHAPE_META = {"obs": {"object": [3], "agentview_image": [3, 8, 8]}, "action_dim": 2}


def _stats() -> NormalizationStats:
    rng = np.random.default_rng(0)
    obs = rng.normal(5.0, 2.0, (500, 3)).astype(np.float32)
    obs[:, 2] = 1.0  # a constant dimension
    return NormalizationStats.compute({"object": obs}, rng.uniform(-3, 7, (500, 2)).astype(np.float32))


def test_modes_round_trip_and_images_pass_through() -> None:
    stats = _stats()
    norm = Normalizer.from_stats(stats, SHAPE_META, obs_mode="gaussian", action_mode="minmax")
    obs = torch.tensor(np.random.default_rng(1).normal(5.0, 2.0, (4, 10, 3)), dtype=torch.float32)
    obs[..., 2] = 1.0
    img = torch.rand(4, 10, 3, 8, 8)
    out = norm.normalize_obs({"object": obs, "agentview_image": img})
    assert out["agentview_image"] is img
    ref = (obs - torch.tensor(stats.obs["object"].mean)) / torch.tensor(np.maximum(stats.obs["object"].std, 1))
    torch.testing.assert_close(out["object"][..., :2], ref[..., :2])
    torch.testing.assert_close(out["object"][..., 2], torch.zeros(4, 10))  # constant dim: centred, not divided by 0
    act = torch.tensor([[-3.0, -3.0], [7.0, 7.0]])
    lo, hi = stats.actions.min, stats.actions.max
    scaled = norm.normalize_actions(torch.tensor(np.stack([lo, hi])))
    torch.testing.assert_close(scaled, torch.tensor([[-1.0, -1.0], [1.0, 1.0]]))
    torch.testing.assert_close(norm.unnormalize_actions(norm.normalize_actions(act)), act)
    # The same numbers as the data layer's own normalization.
    np.testing.assert_allclose(
        norm.normalize_actions(act).numpy(), stats.normalize("actions", act.numpy(), mode="min_max"), rtol=1e-6
    )


def test_to_dict_from_dict_and_state_dict() -> None:
    norm = Normalizer.from_stats(_stats(), SHAPE_META)
    again = Normalizer.from_dict(norm.to_dict())
    for k in norm.state_dict():
        assert torch.equal(norm.state_dict()[k], again.state_dict()[k]), k
    assert again.fields["object"].mode == "gaussian" and again.fields["actions"].mode == "minmax"
    ident = Normalizer.identity(SHAPE_META)
    x = torch.randn(2, 2)
    assert torch.equal(ident.unnormalize_actions(x), x)


def test_bad_stats_name_the_field() -> None:
    with pytest.raises(KeyError, match="'object'.*'std'"):
        Normalizer.from_stats({"obs": {"object": {"mean": [0, 0, 0]}}}, SHAPE_META)
    with pytest.raises(ValueError, match="'object'.*has 2 values"):
        Normalizer.from_stats({"obs": {"object": {"mean": [0, 0], "std": [1, 1]}}}, SHAPE_META)
    with pytest.raises(ValueError, match="unknown normalization mode"):
        Normalizer.from_stats(_stats(), SHAPE_META, obs_mode="zscore")
