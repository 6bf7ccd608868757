"""Diffusion Policy, pure torch: UNet shapes, the guidance seam, sampling determinism, learning."""

from __future__ import annotations

import pytest
import torch

from guides_pl.policies.configuration_diffusion import DiffusionConfig
from guides_pl.policies.modeling_diffusion import DiffusionPolicy
from guides_pl.policies.normalizer import Normalizer
from guides_pl.policies.unet1d import ConditionalUnet1D

LOW_DIM = {"robot0_eef_pos": [3], "robot0_eef_quat": [4], "robot0_gripper_qpos": [2], "object": [10]}
SHAPE_META = {"obs": dict(LOW_DIM), "action_dim": 7}
IMG_SHAPE_META = {"obs": {**LOW_DIM, "agentview_image": [3, 32, 32]}, "action_dim": 7}
TINY = dict(down_dims=[16, 32], diffusion_step_embed_dim=16, horizon=16)


def _batch(shape_meta: dict, b: int = 3, t: int = 16, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    obs = {k: torch.rand(b, t, *s, generator=g) for k, s in shape_meta["obs"].items()}
    return {"obs": obs, "actions": torch.rand(b, t, shape_meta["action_dim"], generator=g) * 2 - 1,
            "pad_mask": torch.ones(b, t, dtype=torch.bool)}


def _policy(shape_meta: dict = SHAPE_META, **overrides) -> DiffusionPolicy:
    torch.manual_seed(0)
    return DiffusionPolicy(DiffusionConfig.cpu(**{**TINY, **overrides}), shape_meta).eval()


@pytest.mark.parametrize("down_dims", [[16], [16, 32], [16, 32, 64]])
def test_unet_keeps_shape_and_uses_conditioning(down_dims):
    torch.manual_seed(0)
    net = ConditionalUnet1D(action_dim=7, global_cond_dim=12, down_dims=down_dims, kernel_size=5, n_groups=8,
                            diffusion_step_embed_dim=16)
    x = torch.randn(2, 16, 7)
    cond = torch.randn(2, 12)
    out = net(x, torch.tensor([3, 50]), cond)
    assert out.shape == (2, 16, 7)
    assert not torch.allclose(out, net(x, torch.tensor([3, 50]), cond + 1.0))  # FiLM conditioning acts
    assert not torch.allclose(out, net(x, torch.tensor([4, 51]), cond))  # step embedding acts
    assert net(x, 7, cond).shape == (2, 16, 7)  # scalar timestep broadcast


def test_unet_rejects_bad_shapes():
    net = ConditionalUnet1D(7, 12, down_dims=[16, 32, 64], diffusion_step_embed_dim=16)
    with pytest.raises(ValueError, match="divisible by 4"):
        net(torch.randn(1, 10, 7), 0, torch.randn(1, 12))
    with pytest.raises(ValueError, match="global_cond"):
        net(torch.randn(1, 16, 7), 0, torch.randn(1, 5))
    with pytest.raises(ValueError, match="n_groups"):
        ConditionalUnet1D(7, 12, down_dims=[12, 24], n_groups=8)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="horizon"):
        DiffusionConfig(horizon=12, down_dims=[32, 64, 128, 256])
    with pytest.raises(ValueError, match="n_action_steps"):
        DiffusionConfig(n_action_steps=16)
    with pytest.raises(ValueError, match="num_inference_steps"):
        DiffusionConfig(num_inference_steps=500)
    cfg = DiffusionConfig()
    assert (cfg.obs_horizon, cfg.horizon, cfg.n_action_steps, cfg.seq_length) == (2, 16, 8, 15)
    assert DiffusionConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match=r"DiffusionConfig: unknown fields \['horizonn'\]"):
        DiffusionConfig.from_dict({"horizonn": 3})


@pytest.mark.parametrize("shape_meta", [SHAPE_META, IMG_SHAPE_META], ids=["low_dim", "image"])
def test_policy_shapes(shape_meta):
    policy = _policy(shape_meta)
    batch = _batch(shape_meta)
    latent = policy.encode({k: v[:, :2] for k, v in batch["obs"].items()})
    d = 19 + (32 if "agentview_image" in shape_meta["obs"] else 0)
    assert latent.shape == (3, 2, d) == (3, policy.obs_horizon, policy.latent_dim)
    eps = policy.decode(latent, torch.randn(3, 16, 7), torch.tensor([0, 5, 99]))
    assert eps.shape == (3, 16, 7)
    policy.train()
    loss = policy.compute_loss(batch)["loss"]
    assert loss.dim() == 0 and torch.isfinite(loss)
    loss.backward()
    assert all(p.grad is not None for p in policy.unet.parameters())
    policy.eval()
    actions = policy.act(batch["obs"])  # T = 16 frames given: the last T_o are used
    assert actions.shape == (3, 8, 7)
    enc = {id(p) for p in policy.encoder_parameters()}
    dec = {id(p) for p in policy.decoder_parameters()}
    assert enc.isdisjoint(dec) and len(enc | dec) == len(list(policy.parameters()))


def test_projected_latent_and_uint8_images():
    policy = _policy(IMG_SHAPE_META, latent_dim=24, phi_hidden_dims=[32])
    obs = {k: torch.rand(2, 2, *s) for k, s in LOW_DIM.items()}
    img = torch.randint(0, 256, (2, 2, 32, 32, 3), dtype=torch.uint8)  # HWC uint8, as envs render
    lat_u8 = policy.encode({**obs, "agentview_image": img})
    lat_f = policy.encode({**obs, "agentview_image": img.permute(0, 1, 4, 2, 3).float() / 255})
    assert lat_u8.shape == (2, 2, 24)
    torch.testing.assert_close(lat_u8, lat_f)


def test_guidance_changes_actions_and_zero_guidance_is_none():
    policy = _policy()
    obs = {k: v[:, :2] for k, v in _batch(SHAPE_META)["obs"].items()}

    def act(guidance):
        return policy.act(obs, guidance=guidance, generator=torch.Generator().manual_seed(7))

    base = act(None)
    torch.testing.assert_close(act(torch.zeros(3, policy.latent_dim)), base, rtol=0, atol=0)
    torch.testing.assert_close(act(torch.zeros(3, 2, policy.latent_dim)), base, rtol=0, atol=0)
    g = torch.randn(3, policy.latent_dim, generator=torch.Generator().manual_seed(1))
    assert (act(g) - base).abs().max() > 1e-3
    per_frame = torch.stack([g, -g], dim=1)  # (B, T_o, D) differs from broadcasting g
    assert (act(per_frame) - act(g)).abs().max() > 1e-3
    with pytest.raises(ValueError, match="cannot be added"):
        act(torch.zeros(3, policy.latent_dim + 1))
    # The loss sees guidance too, and zero guidance leaves it unchanged.
    batch = _batch(SHAPE_META)
    losses = []
    for gd in (None, torch.zeros(3, policy.latent_dim), g * 10):
        torch.manual_seed(3)
        losses.append(policy.compute_loss(batch, guidance=gd)["loss"])
    assert losses[0] == losses[1] and losses[0] != losses[2]


def test_ddim_is_deterministic_with_a_seeded_generator():
    policy = _policy()
    obs = {k: v[:, :2] for k, v in _batch(SHAPE_META)["obs"].items()}
    a1 = policy.act(obs, generator=torch.Generator().manual_seed(11))
    a2 = policy.act(obs, generator=torch.Generator().manual_seed(11))
    a3 = policy.act(obs, generator=torch.Generator().manual_seed(12))
    torch.testing.assert_close(a1, a2, rtol=0, atol=0)
    assert (a1 - a3).abs().max() > 1e-4
    # DDPM draws per-step noise from the same generator: also reproducible.
    d1 = policy.act(obs, generator=torch.Generator().manual_seed(5), scheduler="DDPM", num_inference_steps=100)
    d2 = policy.act(obs, generator=torch.Generator().manual_seed(5), scheduler="DDPM", num_inference_steps=100)
    torch.testing.assert_close(d1, d2, rtol=0, atol=0)


def test_actions_come_back_in_raw_units():
    stats = {"actions": {"min": [-2.0] * 7, "max": [6.0] * 7, "mean": [0.0] * 7, "std": [1.0] * 7}}
    policy = DiffusionPolicy(DiffusionConfig.cpu(**TINY), SHAPE_META,
                             normalizer=Normalizer.from_stats(stats, SHAPE_META, "minmax", "minmax")).eval()
    obs = {k: v[:, :2] for k, v in _batch(SHAPE_META)["obs"].items()}
    actions = policy.act(obs, generator=torch.Generator().manual_seed(0))
    # clip_sample keeps normalized actions in [-1, 1]: raw ones in [min, max].
    assert actions.min() >= -2.0 - 1e-5 and actions.max() <= 6.0 + 1e-5
    assert actions.max() > 2.0 or actions.min() < 2.0  # not collapsed to the centre


def test_loss_decreases_on_tiny_overfit():
    # Smooth trajectories whose phase depends on the observation, like real action chunks.
    batch = _batch(SHAPE_META, b=4)
    steps = torch.arange(16).float()
    phase = batch["obs"]["object"][:, 0, :7] * 6
    batch["actions"] = 0.8 * torch.sin(0.25 * steps[None, :, None] + phase[:, None, :])
    torch.manual_seed(0)
    # One UNet level learns fastest per step; depth is covered by the shape tests.
    policy = DiffusionPolicy(DiffusionConfig.cpu(down_dims=[64], diffusion_step_embed_dim=32), SHAPE_META).train()

    def held_out_loss() -> float:  # same noise and timesteps every time
        torch.manual_seed(123)
        with torch.no_grad():
            return sum(policy.compute_loss(batch)["loss"].item() for _ in range(8)) / 8

    before = held_out_loss()
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    for _ in range(60):
        loss = policy.compute_loss(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = held_out_loss()
    assert after < 0.5 * before, (before, after)


def test_obs_key_errors_are_clear():
    with pytest.raises(KeyError, match="not in the data's shape_meta"):
        DiffusionPolicy(DiffusionConfig.cpu(**TINY, obs_keys=["nope"]), SHAPE_META)
    policy = _policy()
    with pytest.raises(KeyError, match="robot0_eef_pos"):
        policy.act({"object": torch.zeros(1, 2, 10)})
    with pytest.raises(ValueError, match="2 observation frames"):
        policy.act({k: torch.zeros(1, 1, *s) for k, s in LOW_DIM.items()})
