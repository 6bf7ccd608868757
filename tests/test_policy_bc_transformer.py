"""BC-Transformer policy: the φ/D seam, guidance, normalization, learning on a real batch."""

from __future__ import annotations

import pytest
import torch

from guides_pl.policies.configuration_bc_transformer import BCTransformerConfig
from guides_pl.policies.lightning_modules import BCTransformerModule
from guides_pl.policies.modeling_bc_transformer import BCTransformerPolicy

A = 7
LOW = {"robot0_eef_pos": [3], "robot0_eef_quat": [4], "robot0_gripper_qpos": [2], "object": [10]}


def tiny(**kw) -> BCTransformerConfig:
    base = dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2, rgb_feature_dimension=8,
                rgb_pool_kwargs={"num_kp": 4, "learnable_temperature": False, "temperature": 1.0, "noise_std": 0.0})
    base.update(kw)
    return BCTransformerConfig(**base)


def make_batch(b: int, t: int, gen: torch.Generator, image: bool = False) -> dict:
    obs = {k: torch.randn(b, t, *s, generator=gen) for k, s in LOW.items()}
    if image:
        obs["agentview_image"] = torch.rand(b, t, 3, 16, 16, generator=gen)
    return {"obs": obs, "actions": torch.rand(b, t, A, generator=gen) * 2 - 1, "pad_mask": torch.ones(b, t, dtype=torch.bool)}


def stats_of(batch: dict) -> dict:
    def st(x: torch.Tensor) -> dict:
        x = x.reshape(-1, x.shape[-1])
        return {"mean": x.mean(0).tolist(), "std": x.std(0).tolist(), "min": x.min(0).values.tolist(),
                "max": x.max(0).values.tolist()}

    return {"obs": {k: st(v) for k, v in batch["obs"].items() if v.dim() == 3}, "actions": st(batch["actions"])}


def build(config: BCTransformerConfig, image: bool = False, stats: dict | None = None) -> BCTransformerModule:
    obs = dict(LOW)
    if image:
        obs["agentview_image"] = [3, 16, 16]
    m = BCTransformerModule(config=config)
    m.build({"obs": obs, "action_dim": A}, stats)
    return m


def test_phi_output_is_transformer_width_and_guidance_is_added_there() -> None:
    gen = torch.Generator().manual_seed(0)
    batch = make_batch(3, 4, gen, image=True)
    m = build(tiny(), image=True, stats=stats_of(batch))
    policy = m.policy
    assert isinstance(policy, BCTransformerPolicy)
    policy.eval()
    z = policy.encode(batch["obs"])
    assert z.shape == (3, 4, 16) and policy.latent_dim == 16 and policy.obs_horizon == 4
    dist = policy.decode(z)
    assert dist.batch_shape == (3, 4) and dist.event_shape == (A,)
    zero = policy.compute_loss(batch, guidance=torch.zeros(3, 16))["loss"]
    assert torch.equal(zero, policy.compute_loss(batch)["loss"])
    g = torch.randn(3, 16, generator=gen)
    per_step = policy.compute_loss(batch, guidance=g[:, None].expand(3, 4, 16))["loss"]
    assert torch.allclose(policy.compute_loss(batch, guidance=g)["loss"], per_step)
    assert not torch.allclose(per_step, zero)
    with pytest.raises(ValueError, match="cannot be added"):
        policy.compute_loss(batch, guidance=torch.zeros(3, 15))


def test_encoder_and_decoder_parameters_partition_the_policy() -> None:
    policy = build(tiny(), image=True).policy
    phi = {id(p) for p in policy.encoder_parameters()}
    dec = {id(p) for p in policy.decoder_parameters()}
    assert phi and dec and not phi & dec
    assert phi | dec == {id(p) for p in policy.parameters()}
    # D is exactly robomimic's GMM head (ObservationDecoder).
    assert dec == {id(p) for p in policy.net.nets["decoder"].parameters()}


def test_learns_a_fixed_batch_and_acts_in_raw_action_space() -> None:
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    batch = make_batch(16, 4, gen)
    batch["actions"] = batch["actions"] * 3 + 5  # raw actions far outside [-1, 1]
    m = build(tiny(action_normalization="minmax", emb_dropout=0.0, attn_dropout=0.0, block_output_dropout=0.0),
              stats=stats_of(batch))
    opt = torch.optim.AdamW(m.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        loss = m.policy.compute_loss(batch)["loss"]
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first - 5.0, (first, loss.item())
    m.eval()
    act = m.policy.act(batch["obs"])
    assert act.shape == (16, 1, A)
    # Unnormalized back into the data's range, and far closer to the demonstrated actions than
    # the best constant guess (the mean action).
    target = batch["actions"][:, -1]
    err = (act[:, 0] - target).abs().mean()
    baseline = (target - target.mean(0)).abs().mean()
    assert err < 0.5 * baseline, (err, baseline)


def test_history_padding_missing_keys_and_image_formats() -> None:
    gen = torch.Generator().manual_seed(2)
    batch = make_batch(2, 4, gen, image=True)
    policy = build(tiny(), image=True, stats=stats_of(batch)).policy.eval()
    # A 1-frame history is padded by repeating the first frame, as robomimic pads episode starts.
    one = {k: v[:, :1] for k, v in batch["obs"].items()}
    rep = {k: v[:, :1].expand(-1, 4, *v.shape[2:]) for k, v in batch["obs"].items()}
    assert torch.allclose(policy.encode(one), policy.encode(rep))
    # uint8 HWC frames straight from an env equal float CHW frames in [0, 1].
    u8 = (batch["obs"]["agentview_image"] * 255).round().to(torch.uint8)
    as_float = dict(batch["obs"], agentview_image=u8.float() / 255)
    as_env = dict(batch["obs"], agentview_image=u8.permute(0, 1, 3, 4, 2).contiguous())
    torch.manual_seed(3)
    a1 = policy.act(as_float)
    torch.manual_seed(3)
    a2 = policy.act(as_env)
    assert torch.allclose(a1, a2)
    with pytest.raises(KeyError, match="object"):
        policy.act({k: v for k, v in batch["obs"].items() if k != "object"})
    with pytest.raises(ValueError, match="frame_stack"):
        policy.compute_loss({k: (v[:, :2] if k == "actions" else v) for k, v in batch.items() if k != "obs"}
                            | {"obs": {k: v[:, :2] for k, v in batch["obs"].items()}})


def test_config_validation_and_unknown_fields() -> None:
    with pytest.raises(ValueError, match="divisible"):
        BCTransformerConfig(embed_dim=10, num_heads=3)
    with pytest.raises(ValueError, match="unknown fields"):
        BCTransformerModule(config={"embed_dim": 16, "not_a_field": 1})
    with pytest.raises(ValueError, match="lr_scheduler"):
        BCTransformerModule(lr_scheduler="nope")
    with pytest.raises(RuntimeError, match="not built"):
        BCTransformerModule()(make_batch(1, 10, torch.Generator())["obs"])


@pytest.mark.parametrize("supervise_all_steps", [False, True])
def test_fast_attention_matches_robomimic_modules(supervise_all_steps: bool) -> None:
    """SDPA + last-frame-only forward compute robomimic's loss and gradients, with its parameters."""
    gen = torch.Generator().manual_seed(4)
    batch = make_batch(5, 4, gen)
    cfg = dict(emb_dropout=0.0, attn_dropout=0.0, block_output_dropout=0.0, num_layers=2,
               supervise_all_steps=supervise_all_steps)
    fast = build(tiny(fast_attention=True, **cfg), stats=stats_of(batch))
    ref = build(tiny(fast_attention=False, **cfg), stats=stats_of(batch))
    ref.load_state_dict(fast.state_dict())
    assert type(ref.policy.net.nets["transformer"].nets["transformer"][0].nets["attention"]).__name__ == "CausalSelfAttention"
    lf, lr = fast.policy.compute_loss(batch)["loss"], ref.policy.compute_loss(batch)["loss"]
    torch.testing.assert_close(lf, lr, rtol=1e-5, atol=1e-5)
    lf.backward()
    lr.backward()
    for (name, a), b in zip(fast.named_parameters(), ref.parameters(), strict=True):
        if b.grad is not None:
            torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-6, msg=name)
    fast.eval()
    ref.eval()
    torch.testing.assert_close(fast.policy.encode(batch["obs"]), ref.policy.encode(batch["obs"]), rtol=1e-5, atol=1e-5)
