"""robomimic's epoch (`epoch_every_n_steps` gradient steps) through the data module's sampler:
exact step counts for the base fit and the guidance fine-tune, passes that wrap inside an epoch,
no patched data-module methods, and a resume mid-epoch that sees the same batches and ends
with the same weights (at epoch ends: tests/test_checkpoint_resume.py, test_kill_resume.py)."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch

from guides_pl.data import RobomimicDataModule
from guides_pl.data.loader import EpochSampler

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
TINY = dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2)
BATCH = 16


class Record(pl.Callback):
    """(epoch, actions) of every training batch."""

    def __init__(self) -> None:
        self.batches: list[tuple[int, torch.Tensor]] = []

    def on_train_batch_start(self, trainer: pl.Trainer, module: pl.LightningModule, batch, idx: int) -> None:
        self.batches.append((trainer.current_epoch, batch["actions"].clone()))

    def steps_per_epoch(self) -> list[int]:
        epochs = [e for e, _ in self.batches]
        return [epochs.count(e) for e in sorted(set(epochs))]


def _dm(path: Path) -> RobomimicDataModule:
    return RobomimicDataModule(str(path), obs_keys=LOW_DIM, frame_stack=4, batch_size=BATCH, train_filter_key=None,
                               valid_filter_key=None)


def _trainer(root: Path, callbacks: list, **kw) -> pl.Trainer:
    return pl.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                      enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0,
                      default_root_dir=str(root), callbacks=callbacks, **kw)


def _steps_that_wrap(path: Path) -> int:
    """More gradient steps per epoch than one pass over the training windows holds."""
    dm = _dm(path)
    dm.setup("fit")
    return -(-len(dm.train_dataset) // BATCH) + 2


def test_sampler_draws_num_samples_in_fresh_passes() -> None:
    s = EpochSampler(10, shuffle=True, seed=3, num_samples=25)
    s.set_epoch(1)
    order = list(s)
    assert len(order) == len(s) == 25
    # Three passes (two full permutations and the start of a third), as robomimic restarts its iterator.
    assert sorted(order[:10]) == sorted(order[10:20]) == list(range(10)) and len(set(order[20:])) == 5
    assert order == list(s)  # the order depends on (seed, epoch) only
    s.set_epoch(2)
    assert list(s) != order
    # Pass p of epoch e is the one-pass sampler's epoch e * passes + p.
    single = EpochSampler(10, shuffle=True, seed=3)
    single.set_epoch(1 * 3 + 1)
    assert order[10:20] == list(single)
    with pytest.raises(ValueError, match="empty training set"):
        EpochSampler(0, num_samples=4)


def test_base_fit_and_finetune_epochs_are_exactly_the_steps(tiny_guides_ckpt: tuple[Path, Path],
                                                             tmp_path: Path) -> None:
    from guides_pl.guidance.finetune import GuidanceFinetune
    from guides_pl.policies.lightning_modules import BCTransformerModule

    _, labeled = tiny_guides_ckpt
    steps = _steps_that_wrap(labeled)
    pl.seed_everything(0)
    dm, rec = _dm(labeled), Record()
    trainer = _trainer(tmp_path / "base", [rec], max_epochs=2)
    trainer.fit(BCTransformerModule(config=dict(TINY), epoch_every_n_steps=steps), datamodule=dm)
    assert rec.steps_per_epoch() == [steps, steps] and trainer.global_step == 2 * steps
    # Through the public hook only: the data module's own method, never a patched one.
    assert "train_dataloader" not in vars(dm) and dm.epoch_every_n_steps == steps
    base = tmp_path / "base.ckpt"
    trainer.save_checkpoint(str(base))

    # The fine-tune counts the base's epoch ("base"): the same steps per epoch, on the same data module.
    module = GuidanceFinetune(str(base), aem={"d_aem": 8}, schedule_override=2, eta_budget=None)
    assert module.epoch_definition() == {"kind": "gradient_steps", "steps": steps}
    rec = Record()
    trainer = _trainer(tmp_path / "guides", [rec], max_epochs=2)
    trainer.fit(module, datamodule=dm)
    assert rec.steps_per_epoch() == [steps, steps] and trainer.global_step == 2 * steps
    # An explicit epoch of the fine-tune's own: the latest module fit on the data module sets it.
    module = GuidanceFinetune(str(base), aem={"d_aem": 8}, schedule_override=1, eta_budget=None,
                              epoch_every_n_steps=2)
    rec = Record()
    _trainer(tmp_path / "own", [rec], max_epochs=1).fit(module, datamodule=dm)
    assert rec.steps_per_epoch() == [2] and dm.epoch_every_n_steps == 2


def test_resume_mid_epoch_sees_the_same_batches_and_ends_bit_exact(lift_hdf5: Path, tmp_path: Path) -> None:
    from lightning.pytorch.callbacks import ModelCheckpoint

    from guides_pl.policies.lightning_modules import BCTransformerModule

    steps = _steps_that_wrap(lift_hdf5)
    stop = steps - 1  # mid-epoch, after the epoch's first pass ran out

    def run(root: Path, ckpt: Path | None = None, seed: int = 0) -> tuple[Record, BCTransformerModule]:
        pl.seed_everything(seed)
        rec = Record()
        save = ModelCheckpoint(dirpath=root, every_n_train_steps=1, save_top_k=-1, filename="{step}")
        # Dropout on, and a per-step cosine schedule, whose `estimated_stepping_batches` builds the
        # loader before Lightning restores its position (found here: the epoch restarted).
        module = BCTransformerModule(config=dict(TINY), epoch_every_n_steps=steps, lr=1e-3,
                                     lr_scheduler="cosine", lr_warmup_steps=2)
        _trainer(root, [rec, save], max_epochs=2).fit(module, datamodule=_dm(lift_hdf5), ckpt_path=ckpt)
        return rec, module

    full, straight = run(tmp_path / "full")
    resumed, module = run(tmp_path / "resumed", ckpt=tmp_path / "full" / f"step={stop}.ckpt", seed=123)
    assert len(full.batches) == 2 * steps and len(resumed.batches) == 2 * steps - stop
    for (ea, a), (eb, b) in zip(full.batches[stop:], resumed.batches, strict=True):
        assert ea == eb
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # The RNG is restored before the first resumed step (found here: a mid-epoch resume runs no
    # on_train_epoch_start, so dropout drew from the new process's seed).
    a, b = straight.state_dict(), module.state_dict()
    assert [k for k in a if not torch.equal(a[k], b[k])] == []
    # Epochs are shuffled differently, and a pass wraps inside each epoch.
    assert not torch.equal(full.batches[0][1], full.batches[steps][1])
    assert np.isfinite([x.sum().item() for _, x in full.batches]).all()
