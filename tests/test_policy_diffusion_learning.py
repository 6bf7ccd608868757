"""Diffusion Policy on real demo windows: the executed chunk's position in the prediction, and
that the observation conditions the denoiser (it learns which actions follow which state)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from guides_pl.data import RobomimicDataModule
from guides_pl.data.dataset import collate_windows
from guides_pl.policies.configuration_diffusion import DiffusionConfig
from guides_pl.policies.modeling_diffusion import DiffusionPolicy

SHAPE_META = {"obs": {"robot0_eef_pos": [3], "object": [10]}, "action_dim": 7}


def test_act_executes_the_chunk_from_the_current_step():
    # Chi et al.: of the H predicted actions (index 0 = the first observation frame), the executed
    # ones start at the current frame, T_o - 1, in raw units.
    stats = {"actions": {"min": [-2.0] * 7, "max": [6.0] * 7}}
    torch.manual_seed(0)
    policy = DiffusionPolicy(DiffusionConfig.cpu(down_dims=[16, 32], diffusion_step_embed_dim=16, obs_horizon=3,
                                                 n_action_steps=5), SHAPE_META, stats=stats).eval()
    obs = {k: torch.rand(2, 3, *s) for k, s in SHAPE_META["obs"].items()}
    full = policy.normalizer.unnormalize_actions(
        policy.sample_actions(policy.encode(obs), generator=torch.Generator().manual_seed(4)))
    executed = policy.act(obs, generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(executed, full[:, 2:7], rtol=0, atol=0)


def _windows(path: Path) -> tuple[dict, RobomimicDataModule]:
    """Every training window of the demos as one batch, and the data module (stats, shape_meta)."""
    dm = RobomimicDataModule(str(path), obs_keys=["robot0_eef_pos", "robot0_gripper_qpos", "object"],
                             frame_stack=2, seq_length=15, batch_size=64, split_ratio=0.0)
    dm.setup("fit")
    ds = dm.train_dataset
    return collate_windows(ds.__getitems__(list(range(len(ds))))), dm


@pytest.mark.slow
def test_learns_state_conditioned_chunks_from_collected_lift_demos(lift_hdf5: Path):
    data, dm = _windows(lift_hdf5)
    torch.manual_seed(0)
    policy = DiffusionPolicy(DiffusionConfig.cpu(down_dims=[32, 64], diffusion_step_embed_dim=32), dm.shape_meta,
                             stats=dm.stats).train()
    n = data["actions"].shape[0]
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3, weight_decay=1e-6)
    gen = np.random.default_rng(0)
    for _ in range(400):
        idx = torch.as_tensor(gen.choice(n, 64, replace=False))
        batch = {"obs": {k: v[idx] for k, v in data["obs"].items()}, "actions": data["actions"][idx]}
        loss = policy.compute_loss(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    idx = torch.as_tensor(np.random.default_rng(1).choice(n, min(n, 256), replace=False))
    batch = {"obs": {k: v[idx] for k, v in data["obs"].items()}, "actions": data["actions"][idx]}
    shuffled = {"obs": {k: v[torch.roll(torch.arange(len(idx)), 7)] for k, v in batch["obs"].items()},
                "actions": batch["actions"]}
    with torch.no_grad():
        torch.manual_seed(5)
        true_loss = sum(policy.compute_loss(batch)["loss"].item() for _ in range(4))
        torch.manual_seed(5)
        shuffled_loss = sum(policy.compute_loss(shuffled)["loss"].item() for _ in range(4))
    # Far below the 1.0 of predicting no noise, and the state matters: another window's state
    # gives a clearly worse denoiser.
    assert true_loss / 4 < 0.25, true_loss / 4
    assert true_loss < 0.7 * shuffled_loss, (true_loss, shuffled_loss)
    # The sampled executed chunk (DDIM-10) opens/closes the gripper as the demo does at that state
    # (the fixture demos close it in 44% of steps, so a state-blind sampler scores ~0.5; measured 0.83).
    actions = policy.act({k: v[:, :2] for k, v in batch["obs"].items()}, generator=torch.Generator().manual_seed(0))
    demo = batch["actions"][:, 1:9]
    agree = (torch.sign(actions[..., -1]) == torch.sign(demo[..., -1])).float().mean().item()
    assert agree > 0.7, agree
