"""DiffusionPolicyModule under Lightning on collected Lift demos: EMA in checkpoints, exact resume,
rebuilding without a data module."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from torch.optim.swa_utils import AveragedModel

from guides_pl.data import RobomimicDataModule
from guides_pl.policies.checkpoint import load_policy_module
from guides_pl.policies.configuration_diffusion import DiffusionConfig
from guides_pl.policies.ema import WarmupEMA, ema_decay
from guides_pl.policies.lightning_modules import DiffusionPolicyModule
from guides_pl.policies.modeling_diffusion import DiffusionPolicy

TINY = DiffusionConfig.cpu(down_dims=[16, 32], diffusion_step_embed_dim=16)


def _data(path: Path) -> RobomimicDataModule:
    return RobomimicDataModule(str(path), frame_stack=2, seq_length=15, batch_size=8, split_ratio=0.25)


def _module(**kw) -> DiffusionPolicyModule:
    # robomimic's epoch definition: 3 gradient steps per epoch.
    return DiffusionPolicyModule(TINY, lr=1e-3, lr_scheduler="cosine", lr_warmup_steps=2, epoch_every_n_steps=3, **kw)


class _StopAfter(pl.Callback):
    """Interrupt a run after `epochs` epochs (same max_epochs, so the LR schedule is the same run's)."""

    def __init__(self, epochs: int) -> None:
        self.epochs = epochs

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.current_epoch + 1 >= self.epochs:
            trainer.should_stop = True


def _fit(path: Path, root: Path, max_epochs: int, ckpt_path: str | None = None, stop_after: int | None = None,
         **kw) -> DiffusionPolicyModule:
    pl.seed_everything(0, workers=True)
    module = _module(**kw)
    callbacks: list[pl.Callback] = [
        pl.callbacks.ModelCheckpoint(dirpath=root, filename="{epoch}", every_n_epochs=1, save_top_k=-1)]
    if stop_after is not None:
        callbacks.append(_StopAfter(stop_after))
    trainer = pl.Trainer(max_epochs=max_epochs, accelerator="cpu", logger=False, callbacks=callbacks,
                         enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                         default_root_dir=root, deterministic=True, limit_val_batches=2)
    trainer.fit(module, _data(path), ckpt_path=ckpt_path)
    return module


def test_warmup_ema_matches_the_formula():
    net = torch.nn.Linear(3, 2)
    ema = AveragedModel(net, multi_avg_fn=WarmupEMA(power=0.75, max_decay=0.9))
    expected = [p.detach().clone() for p in net.parameters()]
    ema.update_parameters(net)  # first update copies
    for k in range(1, 30):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(torch.randn_like(p))
        d = ema_decay(k, power=0.75, max_decay=0.9)
        expected = [d * e + (1 - d) * p.detach() for e, p in zip(expected, net.parameters(), strict=True)]
        ema.update_parameters(net)
    for e, p in zip(expected, ema.module.parameters(), strict=True):
        torch.testing.assert_close(p, e)
    assert ema_decay(0) == 0.0 and ema_decay(10**9) == 0.9999 and 0.4 < ema_decay(1) < 0.41


def test_checkpoint_holds_ema_and_resume_is_exact(lift_hdf5: Path, tmp_path: Path):
    full = _fit(lift_hdf5, tmp_path / "full", max_epochs=4)
    _fit(lift_hdf5, tmp_path / "half", max_epochs=4, stop_after=2)
    resumed = _fit(lift_hdf5, tmp_path / "resumed", max_epochs=4, ckpt_path=str(tmp_path / "half" / "epoch=1.ckpt"))

    a = torch.load(tmp_path / "full" / "epoch=3.ckpt", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "epoch=3.ckpt", weights_only=True)
    # EMA weights in state_dict, raw weights and the EMA count alongside; all equal after resume.
    assert a["guides_pl"]["state_dict_weights"] == "ema"
    assert int(a["averaging_state"]["n_averaged"]) == 12 == int(b["averaging_state"]["n_averaged"])
    for key in ("state_dict", "current_model_state"):
        assert a[key].keys() == b[key].keys()
        for name in a[key]:
            torch.testing.assert_close(a[key][name], b[key][name], rtol=0, atol=0, msg=f"{key}/{name}")
    w = "policy.unet.final_conv.1.weight"
    assert not torch.equal(a["state_dict"][w], a["current_model_state"][w])  # EMA lags the raw weights
    # After fit the in-memory module holds the EMA weights (what rollouts in-process use).
    torch.testing.assert_close(full.state_dict()[w], a["state_dict"][w], rtol=0, atol=0)
    torch.testing.assert_close(resumed.state_dict()[w], a["state_dict"][w], rtol=0, atol=0)


def test_loaded_checkpoint_acts_with_ema_weights_and_no_data_module(lift_hdf5: Path, tmp_path: Path):
    _fit(lift_hdf5, tmp_path, max_epochs=1)
    path = tmp_path / "epoch=0.ckpt"
    raw = torch.load(path, weights_only=True)
    module = load_policy_module(path)
    assert isinstance(module, DiffusionPolicyModule) and isinstance(module.policy, DiffusionPolicy)
    for name, value in module.state_dict().items():
        torch.testing.assert_close(value, raw["state_dict"][name], rtol=0, atol=0)
    dm = _data(lift_hdf5)
    dm.setup("fit")
    batch = next(iter(dm.val_dataloader()))
    obs = {k: v[:, :2] for k, v in batch["obs"].items()}
    module.eval()
    actions = module.policy.act(obs, generator=torch.Generator().manual_seed(0))
    assert actions.shape == (obs["object"].shape[0], 8, dm.shape_meta["action_dim"])
    # Raw units out; the normalizer maps the data's [min, max] to [-1, 1], which DDIM clips to.
    normalized = module.policy.normalizer.normalize_actions(actions)
    assert normalized.abs().max() <= 1 + 1e-4 and actions.abs().max() > 1e-3
    torch.testing.assert_close(module.policy.normalizer.fields["actions"].offset,
                               torch.as_tensor((dm.stats.actions.min + dm.stats.actions.max) / 2))
    # Without EMA the checkpoint says so, and holds only the raw weights.
    _fit(lift_hdf5, tmp_path / "noema", max_epochs=1, ema=False)
    plain = torch.load(tmp_path / "noema" / "epoch=0.ckpt", weights_only=True)
    assert plain["guides_pl"]["state_dict_weights"] == "raw" and "current_model_state" not in plain


@pytest.mark.slow
def test_image_policy_trains_one_epoch(lift_hdf5_images: Path, tmp_path: Path):
    dm = RobomimicDataModule(str(lift_hdf5_images), obs_keys=["robot0_eef_pos", "agentview_image"], frame_stack=2,
                             seq_length=15, batch_size=4, split_ratio=0.5)
    module = DiffusionPolicyModule(TINY, lr_scheduler=None, epoch_every_n_steps=2)
    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, num_sanity_val_steps=0, default_root_dir=tmp_path)
    trainer.fit(module, dm)
    assert module.policy.phi.image_keys == ["agentview_image"]
    assert torch.isfinite(trainer.callback_metrics["train/loss"])
