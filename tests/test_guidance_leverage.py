"""Guidance leverage: |Δaction| and validation loss when g is swapped, on a tiny GUIDES checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from guides_pl.experiments.diagnostics.leverage import format_leverage, guidance_leverage, validation_leverage


def _dataset(module, data):
    from guides_pl.data import RobomimicDataModule

    dm = RobomimicDataModule(str(data), frame_stack=module.policy.obs_horizon, batch_size=100, with_instructions=True)
    dm.setup("fit")
    return dm.val_dataset


def test_leverage_result_and_the_windows_whose_label_changes(tiny_guides_ckpt) -> None:
    ckpt, data = tiny_guides_ckpt
    res = guidance_leverage(str(ckpt), str(data))
    from guides_pl.guidance.loading import load_guidance_module

    module = load_guidance_module(str(ckpt))
    ds = _dataset(module, data)
    labels = ds.store.next_action
    frames = ds.frames[:, : ds.frame_stack]
    n_changed = int((labels[frames] != labels[frames[:, -1]][:, None]).any(axis=1).sum())
    v = res["validation"]
    assert v["all"]["n"] == len(ds) and v["changed"]["n"] == n_changed and 0 < n_changed < len(ds)
    for scope in ("all", "changed"):
        s = v[scope]
        assert s["action_norm"]["translation"] > 0
        assert set(s["loss"]) == {"true", "shuffled", "zero"} and all(np.isfinite(list(s["loss"].values())))
        for var in ("shuffled", "zero"):
            assert s[var]["translation"] >= 0 and 0 <= s[var]["gripper_flips"] <= 1
    text = format_leverage(res)
    assert "validation, label changes" in text and "| all windows |" in text


def test_a_decoder_that_reads_g_shows_leverage(tiny_guides_ckpt) -> None:
    """Scaling up ψ's output layer makes g large: the measured |Δaction| and the loss gap grow
    with it (the tiny checkpoint, 4 fine-tune steps from a zero layer, barely moves)."""
    from guides_pl.guidance.loading import load_guidance_module

    ckpt, data = tiny_guides_ckpt
    module = load_guidance_module(str(ckpt)).eval()
    ds = _dataset(module, data)
    small = validation_leverage(module, ds, "next_action")
    with torch.no_grad():
        module.aem.ffn[-1].weight.mul_(1e3)
        module.aem.ffn[-1].bias.mul_(1e3)
    big = validation_leverage(module, ds, "next_action")
    for var in ("shuffled", "zero"):
        assert big["all"][var]["translation"] > 10 * max(small["all"][var]["translation"], 1e-6)
    assert abs(big["all"]["loss"]["zero"] - big["all"]["loss"]["true"]) > \
        abs(small["all"]["loss"]["zero"] - small["all"]["loss"]["true"])


@pytest.mark.slow
def test_rollout_states_leverage(tiny_guides_ckpt) -> None:
    ckpt, data = tiny_guides_ckpt
    res = guidance_leverage(str(ckpt), str(data), rollouts=1, horizon=5, max_windows=50)
    r = res["rollout"]
    assert r["n"] == 5 and r["action_norm"]["translation"] > 0 and "rollout states" in format_leverage(res)
