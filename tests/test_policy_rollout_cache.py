"""Rollout speed-ups of the BC-Transformer (window cache, last-frame-only act) give the actions of
the full computation, on a real Lift episode with camera images."""

from __future__ import annotations

import copy
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from guides_pl.policies.frame_cache import WindowCache
from guides_pl.policies.lightning_modules import BCTransformerModule
from guides_pl.policies.rollout import GuidablePolicyRollout

LOW = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
T = 4


def _episode(path: Path, steps: int) -> list[dict[str, np.ndarray]]:
    """The env-like obs dicts of demo_0: low-dim float64, images (H, W, 3) uint8."""
    with h5py.File(path, "r") as f:
        g = f["data/demo_0/obs"]
        arrays = {k: np.asarray(g[k][:steps]) for k in (*LOW, "agentview_image")}
    return [{k: v[i] for k, v in arrays.items()} for i in range(len(arrays["object"]))]


def _policy(frames: list[dict[str, np.ndarray]], inject_at: str = "transformer_output"):
    torch.manual_seed(0)
    module = BCTransformerModule(config=dict(
        context_length=T, embed_dim=16, num_layers=2, num_heads=2, rgb_feature_dimension=8, emb_dropout=0.0,
        rgb_pool_kwargs={"num_kp": 4, "learnable_temperature": False, "temperature": 1.0, "noise_std": 0.0}))
    shapes = {k: list(frames[0][k].shape) for k in LOW}
    shapes["agentview_image"] = [3, *frames[0]["agentview_image"].shape[:2]]
    policy = module.build({"obs": shapes, "action_dim": 7})
    policy.set_inject_at(inject_at)
    return policy.eval(), {k: tuple(v) for k, v in shapes.items()}


@pytest.mark.parametrize("inject_at", ["transformer_output", "tokens"])
def test_window_cache_and_last_only_act_give_the_full_computation(lift_hdf5_images: Path, inject_at: str) -> None:
    frames = _episode(lift_hdf5_images, 12)
    policy, shapes = _policy(frames, inject_at)
    reference = copy.deepcopy(policy)
    g = torch.randn(1, policy.latent_dim, generator=torch.Generator().manual_seed(5))  # guided, as GUIDES
    fast = GuidablePolicyRollout(policy, shapes)
    slow = GuidablePolicyRollout(reference, shapes, fast=False)

    def guided(rollout: GuidablePolicyRollout, obs: dict[str, np.ndarray]) -> np.ndarray:
        window = rollout.observe(obs)
        if window is not None:
            rollout.plan(window, guidance=g)
        return rollout.next_action()

    assert isinstance(policy.window_cache, WindowCache) and reference.window_cache is None
    for episode in range(2):
        fast.reset()
        slow.reset()
        for i, obs in enumerate(frames):
            torch.manual_seed(i)
            a_fast = guided(fast, obs)
            torch.manual_seed(i)
            a_slow = guided(slow, obs)
            np.testing.assert_allclose(a_fast, a_slow, rtol=0, atol=1e-5, err_msg=f"episode {episode} step {i}")
    # Per episode: the first window is computed, every later one reuses T-1 frames.
    assert policy.window_cache.hits == {"same": 0, "slide": 2 * (len(frames) - 1), "miss": 2}


def test_gate_and_act_share_phi_and_weight_updates_invalidate(lift_hdf5_images: Path) -> None:
    frames = _episode(lift_hdf5_images, T)
    policy, shapes = _policy(frames)
    reference = copy.deepcopy(policy)
    policy.window_cache = WindowCache()
    calls = []
    policy.net.nets["transformer"].nets["transformer"][0].register_forward_hook(lambda *a: calls.append(1))
    batch = {k: torch.stack([torch.as_tensor(f[k]).float() for f in frames])[None] for k in LOW}
    batch["agentview_image"] = torch.stack([torch.as_tensor(f["agentview_image"]) for f in frames])[None]  # uint8

    with torch.no_grad():
        phi = policy.encode(batch)  # the φ gate's call, then act's on the same window
        torch.manual_seed(0)
        a = policy.act(batch, last_only=True)
        assert len(calls) == 1 and policy.window_cache.hits["same"] == 1
        torch.manual_seed(0)
        torch.testing.assert_close(a, reference.act(batch), rtol=0, atol=1e-5)
        torch.testing.assert_close(phi, reference.encode(batch), rtol=0, atol=0)

        for p in (policy, reference):  # an in-place update (as an optimizer step): nothing stale
            p.net.nets["embed_encoder"].weight.mul_(1.5)
        torch.testing.assert_close(policy.encode(batch), reference.encode(batch), rtol=0, atol=0)
        assert len(calls) == 2 and policy.window_cache.hits["miss"] == 2

        batch["object"][:, 0] += 1.0  # a caller editing its buffer in place: content decides
        torch.testing.assert_close(policy.encode(batch), reference.encode(batch), rtol=0, atol=0)
    # Training mode (and autograd) never consult the cache.
    policy.train()
    n = dict(policy.window_cache.hits)
    policy.encode(batch)
    assert policy.window_cache.hits == n


def test_last_only_act_matches_robomimic_rollout_policy(lift_hdf5: Path, tmp_path: Path) -> None:
    """The rollout path (cache + last-frame-only + `_sample_last`) on a robomimic `.pth` returns
    robomimic's `RolloutPolicy` actions under the same torch seed, step after step."""
    import robomimic.utils.file_utils as FileUtils
    from test_robomimic_import import robomimic_train

    from guides_pl.evaluation.rollout_policy import from_checkpoint

    ckpt = robomimic_train(lift_hdf5, tmp_path / "model_epoch_3.pth")
    theirs, _ = FileUtils.policy_from_checkpoint(ckpt_path=str(ckpt), device=torch.device("cpu"))
    ours = from_checkpoint(str(ckpt))
    theirs.start_episode()
    ours.reset()
    with h5py.File(lift_hdf5, "r") as f:
        g = f["data/demo_0/obs"]
        obs = [{k: np.asarray(g[k][i]) for k in LOW} for i in range(10)]
    for i in range(len(obs)):
        window = {k: np.stack([obs[max(0, j)][k] for j in range(i - 3, i + 1)]) for k in LOW}  # frame stack 4
        torch.manual_seed(i)
        a_rm = theirs(ob=window)
        torch.manual_seed(i)
        np.testing.assert_allclose(ours(obs[i]), a_rm, rtol=0, atol=1e-6)
    assert ours.policy.window_cache.hits["slide"] == len(obs) - 1
