"""Checkpoints: robomimic epoch definition, metadata, rebuild without a data module, exact resume."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
TINY = dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2)


def _datamodule(hdf5: Path):
    from guides_pl.data import RobomimicDataModule

    return RobomimicDataModule(str(hdf5), obs_keys=LOW_DIM, frame_stack=4, seq_length=1, batch_size=8)


def _trainer(tmp: Path, max_epochs: int, stop_after: int | None = None, **kw):
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import Callback, ModelCheckpoint

    class Interrupt(Callback):
        """Stops the run after `stop_after` epochs, as a kill would (same max_epochs, same LR schedule)."""

        def on_train_epoch_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
            if stop_after is not None and trainer.current_epoch + 1 >= stop_after:
                trainer.should_stop = True

    ckpt = ModelCheckpoint(dirpath=tmp, filename="epoch={epoch}", auto_insert_metric_name=False, save_last=True,
                           every_n_epochs=1, save_top_k=-1)
    return pl.Trainer(max_epochs=max_epochs, accelerator="cpu", devices=1, logger=False, callbacks=[ckpt, Interrupt()],
                      enable_progress_bar=False, enable_model_summary=False, limit_val_batches=2,
                      num_sanity_val_steps=2, **kw)


def _module(**kw):
    from guides_pl.policies.lightning_modules import BCTransformerModule

    # Dropout on and a scheduler: resume must restore RNG, optimizer and scheduler state.
    return BCTransformerModule(config=dict(TINY), epoch_every_n_steps=3, lr=1e-3, lr_scheduler="cosine",
                               lr_warmup_steps=2, **kw)


def test_epochs_are_gradient_steps_and_checkpoint_rebuilds_without_datamodule(lift_hdf5: Path, tmp_path: Path) -> None:
    import lightning.pytorch as pl

    from guides_pl.policies.checkpoint import load_policy_module

    pl.seed_everything(0)
    dm = _datamodule(lift_hdf5)
    module = _module()
    trainer = _trainer(tmp_path, max_epochs=2)
    trainer.fit(module, datamodule=dm)
    # robomimic's epoch: 3 gradient steps, whatever the dataset size.
    assert trainer.global_step == 6 and trainer.current_epoch == 2
    assert sorted(p.name for p in tmp_path.glob("*.ckpt")) == ["epoch=0.ckpt", "epoch=1.ckpt", "last.ckpt"]

    raw = torch.load(tmp_path / "last.ckpt", weights_only=True)
    meta = raw["guides_pl"]
    assert meta["kind"] == "base-policy" and meta["architecture"] == "bc_transformer"
    assert meta["epoch_definition"] == {"kind": "gradient_steps", "steps": 3}
    assert meta["epochs_trained"] == 2 and meta["global_step"] == 6
    assert meta["config"]["embed_dim"] == 16
    assert list(meta["shape_meta"]["obs"]) == LOW_DIM and meta["shape_meta"]["action_dim"] == dm.shape_meta["action_dim"]
    assert meta["env_args"]["env_name"] == "Lift" and meta["task_descriptions"] == dm.task_descriptions
    assert set(meta["normalization"]) == {*LOW_DIM, "actions"} and "wandb_run_id" in meta

    loaded = load_policy_module(tmp_path / "last.ckpt")
    assert type(loaded).__name__ == "BCTransformerModule" and not loaded.training
    for (k, a), b in zip(module.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    batch = next(iter(dm.val_dataloader() or dm.train_dataloader()))
    module.eval()
    torch.manual_seed(0)
    a = module.policy.act(batch["obs"])
    torch.manual_seed(0)
    assert torch.equal(a, loaded.policy.act(batch["obs"]))
    # Normalization lives in the policy: raw obs in, raw actions out, no data module needed.
    n = loaded.policy.normalizer.fields["object"]
    mean = torch.tensor(dm.stats.obs["object"].mean)
    assert torch.allclose(n.offset, mean)


def test_resume_from_last_ckpt_is_exact(lift_hdf5: Path, tmp_path: Path) -> None:
    import lightning.pytorch as pl

    pl.seed_everything(0)
    straight = _module()
    _trainer(tmp_path / "a", max_epochs=4).fit(straight, datamodule=_datamodule(lift_hdf5))

    pl.seed_everything(0)
    first = _module()
    interrupted = _trainer(tmp_path / "b", max_epochs=4, stop_after=2)
    interrupted.fit(first, datamodule=_datamodule(lift_hdf5))
    assert interrupted.global_step == 6
    pl.seed_everything(123)  # the resumed process starts from another RNG state
    resumed = _module()
    trainer = _trainer(tmp_path / "b", max_epochs=4)
    trainer.fit(resumed, datamodule=_datamodule(lift_hdf5), ckpt_path=tmp_path / "b" / "last.ckpt")
    assert trainer.global_step == 12

    a, b = straight.state_dict(), resumed.state_dict()
    assert a.keys() == b.keys()
    diff = [k for k in a if not torch.equal(a[k], b[k])]
    assert not diff, diff
    oa = torch.load(tmp_path / "a" / "last.ckpt", weights_only=True)
    ob = torch.load(tmp_path / "b" / "last.ckpt", weights_only=True)
    assert oa["lr_schedulers"] == ob["lr_schedulers"]
    for sa, sb in zip(oa["optimizer_states"][0]["state"].values(), ob["optimizer_states"][0]["state"].values(), strict=True):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_dataset_pass_epochs_when_disabled(lift_hdf5: Path, tmp_path: Path) -> None:
    from guides_pl.policies.lightning_modules import BCTransformerModule

    dm = _datamodule(lift_hdf5)
    module = BCTransformerModule(config=dict(TINY), epoch_every_n_steps=None)
    trainer = _trainer(tmp_path, max_epochs=1, limit_train_batches=1.0)
    trainer.fit(module, datamodule=dm)
    assert trainer.global_step == len(dm.train_dataloader())
    meta = torch.load(tmp_path / "last.ckpt", weights_only=True)["guides_pl"]
    assert meta["epoch_definition"] == {"kind": "dataset_pass"} and meta["epochs_trained"] == 1


def test_no_datamodule_and_no_policy_is_a_clear_error() -> None:
    import lightning.pytorch as pl
    from torch.utils.data import DataLoader

    from guides_pl.policies.lightning_modules import BCTransformerModule

    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", logger=False, enable_progress_bar=False)
    with pytest.raises(RuntimeError, match="shape_meta"):
        trainer.fit(BCTransformerModule(config=dict(TINY)), train_dataloaders=DataLoader([0]))
