"""ψ_η: shapes, zero-init, parameter counts, padding, and that training moves it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from guides_pl.guidance.aem import AuxiliaryEncodingModule, count_aem_parameters, largest_d_aem


@pytest.mark.parametrize("use_task,task_tokens", [(True, True), (True, False), (False, True)])
def test_shapes_zero_init_and_counts(use_task: bool, task_tokens: bool) -> None:
    torch.manual_seed(0)
    aem = AuxiliaryEncodingModule(text_dim=24, latent_dim=40, d_aem=16, n_heads=4, use_task=use_task, task_tokens=task_tokens)
    inst = torch.randn(5, 24)
    task = torch.randn(5, 7, 24) if task_tokens else torch.randn(5, 24)
    g = aem(inst, task)
    assert g.shape == (5, 40)
    assert torch.count_nonzero(g) == 0  # zero-init: GUIDES at step 0 is the base policy
    assert aem.num_parameters() == count_aem_parameters(24, 40, 16, use_task=use_task)


def test_zero_layer_learns_in_one_step_and_then_depends_on_both_texts() -> None:
    torch.manual_seed(0)
    aem = AuxiliaryEncodingModule(text_dim=24, latent_dim=8, d_aem=16, n_heads=2)
    opt = torch.optim.SGD(aem.parameters(), lr=0.5)
    inst, task = torch.randn(4, 24), torch.randn(4, 6, 24)
    target = torch.randn(4, 8)
    for _ in range(3):
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(aem(inst, task), target)
        loss.backward()
        opt.step()
    g = aem(inst, task)
    assert torch.count_nonzero(g) > 0
    # g is a function of the instruction and, through cross-attention, of the task description.
    assert not torch.allclose(aem(inst, task.flip(0)), g)
    assert not torch.allclose(aem(inst.flip(0), task), g)


def test_padded_task_tokens_are_ignored() -> None:
    torch.manual_seed(0)
    aem = AuxiliaryEncodingModule(text_dim=12, latent_dim=6, d_aem=8, n_heads=2, zero_init=False).eval()
    inst, task = torch.randn(2, 12), torch.randn(2, 3, 12)
    padded = torch.cat([task, 100 * torch.randn(2, 4, 12)], dim=1)
    mask = torch.zeros(2, 7, dtype=torch.bool)
    mask[:, 3:] = True
    assert torch.allclose(aem(inst, task), aem(inst, padded, mask), atol=1e-5)


def test_no_task_ablation_ignores_the_task() -> None:
    aem = AuxiliaryEncodingModule(text_dim=12, latent_dim=6, d_aem=8, use_task=False, zero_init=False)
    inst = torch.randn(3, 12)
    assert torch.equal(aem(inst, torch.randn(3, 5, 12)), aem(inst))
    with pytest.raises(ValueError, match="task"):
        AuxiliaryEncodingModule(text_dim=12, latent_dim=6, d_aem=8)(inst)


def test_budget_helper_respects_one_percent_for_the_full_bc_transformer() -> None:
    # robomimic's BC-Transformer preset (embed 512, ~20M parameters): 1% is ~200k.
    d = largest_d_aem(384, 512, budget=200_000)
    assert d is not None and count_aem_parameters(384, 512, d) <= 200_000
    assert largest_d_aem(384, 512, budget=1_000) is None
    with pytest.raises(ValueError, match="divisible"):
        AuxiliaryEncodingModule(24, 8, d_aem=10, n_heads=3)


def test_shipped_full_preset_keeps_eta_within_one_percent_of_theta() -> None:
    """The shipped GUIDES config on the shipped full-size BC-Transformer (robomimic's preset):
    |η| ≤ 1% of |θ|, as the issue and the paper (~0.8%) ask; counted on the built modules."""
    import yaml

    from guides_pl.policies.configuration_bc_transformer import BCTransformerConfig
    from guides_pl.policies.modeling_bc_transformer import BCTransformerPolicy
    from guides_pl.policies.normalizer import Normalizer

    configs = Path(__file__).resolve().parents[1] / "configs"
    policy_cfg = yaml.safe_load((configs / "policy/bc_transformer.yaml").read_text())["model"]["init_args"]["config"]
    aem_cfg = yaml.safe_load((configs / "guidance/guides_bc_transformer.yaml").read_text())["model"]["init_args"]["aem"]
    low_dim = {"robot0_eef_pos": [3], "robot0_eef_quat": [4], "robot0_gripper_qpos": [2], "object": [10]}  # Lift
    shape_meta = {"obs": low_dim, "action_dim": 7, "obs_modalities": {"low_dim": list(low_dim), "rgb": []}}
    policy = BCTransformerPolicy(BCTransformerConfig(**policy_cfg), shape_meta, Normalizer())
    aem = AuxiliaryEncodingModule(384, policy.latent_dim, **aem_cfg)
    theta = sum(p.numel() for p in policy.parameters())
    eta = sum(p.numel() for p in aem.parameters())
    assert eta == count_aem_parameters(384, policy.latent_dim, aem_cfg["d_aem"])
    assert eta / theta <= 0.01, f"|eta| {eta} is {100 * eta / theta:.2f}% of |theta| {theta}"
