"""Where g enters (`inject_at`): old files act exactly as before, g = 0 is the base policy at
every injection point, a non-zero g reaches the action, and φ's parameters follow the point."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from golden_match import assert_matches_golden

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "zoo_actions.pt"


@pytest.mark.parametrize("name", ["lift-bct-base", "lift-bct-control", "lift-bct-guides"])
def test_zoo_files_act_as_before(name: str) -> None:
    """The shipped files (made before `inject_at`) load at the default point and give the actions
    and losses the code before the option gave (tests/golden/make_zoo_actions.py; to float32
    rounding, as the file was written on another CPU: tests/golden_match.py)."""
    import sys

    sys.path.insert(0, str(GOLDEN.parent))
    from make_zoo_actions import actions

    ref = torch.load(GOLDEN, weights_only=True)[name]
    now = actions(name)
    assert torch.equal(now["obs"][next(iter(now["obs"]))], ref["obs"][next(iter(ref["obs"]))])
    assert_matches_golden(now["actions"], ref["actions"])
    assert_matches_golden(now["loss"], ref["loss"], "losses")


def _bc_policy(point: str):
    from guides_pl.policies.lightning_modules import BCTransformerModule

    torch.manual_seed(0)
    module = BCTransformerModule(config={"embed_dim": 16, "num_layers": 1, "num_heads": 2, "context_length": 3})
    policy = module.build({"obs": {"robot0_eef_pos": [3], "object": [4]}, "action_dim": 2})
    policy.set_inject_at(point)
    return policy.eval()


def _dp_policy(point: str):
    from guides_pl.policies.configuration_diffusion import DiffusionConfig
    from guides_pl.policies.modeling_diffusion import DiffusionPolicy

    torch.manual_seed(0)
    cfg = DiffusionConfig.cpu(down_dims=[8, 16], diffusion_step_embed_dim=8, horizon=8, n_action_steps=4,
                              num_inference_steps=3, num_train_timesteps=10)
    policy = DiffusionPolicy(cfg, {"obs": {"robot0_eef_pos": [3], "object": [4]}, "action_dim": 2})
    policy.set_inject_at(point)
    return policy.eval()


CASES = [("bc", "transformer_output"), ("bc", "tokens"), ("dp", "obs_latent"), ("dp", "film")]


def _act(policy, obs, g):
    torch.manual_seed(3)
    if hasattr(policy, "unet"):
        return policy.act(obs, guidance=g, generator=torch.Generator().manual_seed(3))
    return policy.act(obs, guidance=g)


@pytest.mark.parametrize(("arch", "point"), CASES)
def test_zero_guidance_is_the_base_policy_and_nonzero_guidance_moves_it(arch: str, point: str) -> None:
    make = _bc_policy if arch == "bc" else _dp_policy
    base, policy = make(CASES[0 if arch == "bc" else 2][1]), make(point)
    if point == "film":  # the FiLM inputs start at zero; give them weights so g must reach D by them too
        for layer in policy.unet.guidance_film:
            torch.nn.init.normal_(layer[1].weight, std=0.5)
    gen = torch.Generator().manual_seed(1)
    obs = {"robot0_eef_pos": torch.randn(2, 3, 3, generator=gen), "object": torch.randn(2, 3, 4, generator=gen)}
    zero = torch.zeros(2, policy.latent_dim)
    assert torch.equal(_act(base, obs, None), _act(policy, obs, zero))
    g = torch.randn(2, policy.latent_dim, generator=gen)
    assert not torch.allclose(_act(policy, obs, g), _act(policy, obs, zero))


def test_phi_follows_the_injection_point() -> None:
    out_, tok = _bc_policy("transformer_output"), _bc_policy("tokens")
    names = {id(p): n for n, p in tok.named_parameters()}
    phi_tok = {names[id(p)] for p in tok.encoder_parameters()}
    assert not any(".transformer." in n for n in phi_tok) and any("embed_encoder" in n for n in phi_tok)
    assert any(".transformer." in n for n in (names[id(p)] for p in tok.decoder_parameters()))
    n_phi = lambda p: sum(x.numel() for x in p.encoder_parameters())  # noqa: E731
    assert n_phi(out_) > n_phi(tok) and out_.num_parameters() == tok.num_parameters()
    film = _dp_policy("film")
    assert film.num_parameters() > _dp_policy("obs_latent").num_parameters()  # D's own FiLM weights for g
    assert all(p.abs().sum() == 0 for p in film.unet.guidance_film.parameters())
    with pytest.raises(ValueError, match="inject_at='tokens' is not an injection point of DiffusionPolicy"):
        film.set_inject_at("tokens")
