"""RobomimicDataModule on demos collected in robosuite by the scripted expert (tests/conftest.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import lightning.pytorch as pl
import numpy as np
import torch

from guides_pl.data import NormalizationStats, RobomimicDataModule
from guides_pl.data.schema import DEFAULT_LOW_DIM_KEYS


def _raw(path: Path, demo: str, key: str) -> np.ndarray:
    with h5py.File(path, "r") as f:
        return f[f"data/{demo}/{key}"][()]


def test_batch_contract(lift_hdf5: Path) -> None:
    dm = RobomimicDataModule(str(lift_hdf5), frame_stack=10, seq_length=1, batch_size=8, split_ratio=0.25)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert set(batch) == {"obs", "actions", "pad_mask", "task", "task_id"}  # unlabelled file
    assert set(batch["obs"]) == set(DEFAULT_LOW_DIM_KEYS)
    for key, shape in dm.shape_meta["obs"].items():
        assert batch["obs"][key].shape == (8, 10, *shape) and batch["obs"][key].dtype == torch.float32
    assert batch["actions"].shape == (8, 10, dm.shape_meta["action_dim"]) and batch["actions"].dtype == torch.float32
    assert batch["pad_mask"].dtype == torch.bool and batch["pad_mask"].shape == (8, 10)
    assert batch["pad_mask"][:, -1].all()  # the current step (index frame_stack - 1) is always real
    assert batch["task_id"].dtype == torch.long and (batch["task_id"] == 0).all()
    with h5py.File(lift_hdf5, "r") as f:
        assert batch["task"] == [f["data"].attrs["task_description"]] * 8
        assert dm.env_args["env_name"] == "Lift"
    # Raw values: window i of the first training demo has frame i at its current step.
    ds = dm.train_dataset
    demo = ds.store.demo_name[ds.demo_ids[0]]
    first = ds.__getitems__([0, 3])
    pos = _raw(lift_hdf5, demo, "obs/robot0_eef_pos").astype(np.float32)
    np.testing.assert_array_equal(first["obs"]["robot0_eef_pos"][1, -1], pos[3])
    np.testing.assert_array_equal(first["obs"]["robot0_eef_pos"][1, :7], np.repeat(pos[:1], 7, 0))  # padding
    np.testing.assert_array_equal(first["pad_mask"][1], np.arange(10) >= 6)


def test_robomimic_sequence_dataset_reads_our_file(lift_hdf5: Path) -> None:
    """robomimic's own loader reads a collected file, and our windows equal its windows."""
    from robomimic.utils.dataset import SequenceDataset

    keys = list(DEFAULT_LOW_DIM_KEYS)
    with h5py.File(lift_hdf5, "r") as f:
        filter_key = "train" if "mask/train" in f else None
    theirs = SequenceDataset(str(lift_hdf5), obs_keys=keys, dataset_keys=("actions", "rewards", "dones"),
                             frame_stack=2, seq_length=16, get_pad_mask=True, hdf5_cache_mode=None,
                             load_next_obs=True, filter_by_attribute=filter_key)
    dm = RobomimicDataModule(str(lift_hdf5), frame_stack=2, seq_length=16, train_filter_key=filter_key)
    dm.setup()
    assert len(dm.train_dataset) == len(theirs)
    idx = list(range(0, len(theirs), 7))
    ours = dm.train_dataset.__getitems__(idx)
    for j, i in enumerate(idx):
        ref = theirs[i]
        np.testing.assert_allclose(ours["actions"][j], ref["actions"], rtol=1e-6)
        np.testing.assert_array_equal(ours["pad_mask"][j], ref["pad_mask"][:, 0])
        for k in keys:
            np.testing.assert_allclose(ours["obs"][k][j], ref["obs"][k], rtol=1e-6)


def test_images_identical_across_cache_modes(lift_hdf5_images: Path) -> None:
    batches = {}
    for mode in ("all", "low_dim", "none"):
        dm = RobomimicDataModule(str(lift_hdf5_images), rgb_keys=["agentview_image"], frame_stack=2, seq_length=3,
                                 cache_mode=mode, train_filter_key=None, valid_filter_key=None, batch_size=16,
                                 num_workers=1 if mode == "none" else 0)
        dm.setup()
        assert dm.shape_meta["obs"]["agentview_image"] == (3, 32, 32)
        batches[mode] = next(iter(dm.train_dataloader()))  # same seed: same shuffle
    img = batches["all"]["obs"]["agentview_image"]
    assert img.shape == (16, 4, 3, 32, 32) and img.dtype == torch.float32 and 0 <= img.min() and img.max() <= 1
    for mode in ("low_dim", "none"):
        for k, v in batches["all"]["obs"].items():
            torch.testing.assert_close(batches[mode]["obs"][k], v, rtol=0, atol=0)
        torch.testing.assert_close(batches[mode]["actions"], batches["all"]["actions"], rtol=0, atol=0)
    dm8 = RobomimicDataModule(str(lift_hdf5_images), rgb_keys=["agentview_image"], frame_stack=2, seq_length=3,
                              train_filter_key=None, valid_filter_key=None, batch_size=16, uint8_images=True)
    dm8.setup()
    b8 = next(iter(dm8.train_dataloader()))
    assert b8["obs"]["agentview_image"].dtype == torch.uint8  # converted after transfer, on the device
    torch.testing.assert_close(dm8.on_after_batch_transfer(b8, 0)["obs"]["agentview_image"], img)
    ds = dm.train_dataset
    raw = _raw(lift_hdf5_images, ds.store.demo_name[0], "obs/agentview_image")
    got = ds.__getitems__([5])["obs"]["agentview_image"][0, 1]  # current step of window 5 = frame 5
    np.testing.assert_array_equal(got, raw[5].transpose(2, 0, 1))


def _copy_with(src: Path, dst: Path, task: str | None = None, labels: bool = False) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        if task is not None:
            f["data"].attrs["task_description"] = task
        if labels:
            str_dt = h5py.string_dtype("utf-8")
            for demo, grp in f["data"].items():
                n = grp["actions"].shape[0]
                instr = grp.create_group("instructions")
                instr.attrs["labeler"] = "test"
                instr.create_dataset("condition", data=[f"{demo} cond {t} é" for t in range(n)], dtype=str_dt)
                instr.create_dataset("next_action", data=[f"{demo} next {t}" for t in range(n)], dtype=str_dt)
                instr.create_dataset("parsed", data=np.ones(n, dtype=bool))
    return dst


def test_multitask_files_get_task_ids(lift_hdf5: Path, tmp_path: Path) -> None:
    other = _copy_with(lift_hdf5, tmp_path / "other.hdf5", task="lift the cube twice")
    dm = RobomimicDataModule([str(lift_hdf5), str(other)], frame_stack=3, batch_size=64, split_ratio=0.25)
    dm.setup()
    assert dm.task_descriptions[1] == "lift the cube twice" and len(dm.env_args_per_file) == 2
    ds = dm.train_dataset
    batch = ds.__getitems__(list(range(len(ds))))
    assert set(batch["task_id"].tolist()) == {0, 1}
    assert all(dm.task_descriptions[t] == s for t, s in zip(batch["task_id"], batch["task"], strict=True))
    assert (batch["task_id"] == 1).sum() == (batch["task_id"] == 0).sum()  # same demos, same split


def test_instructions_at_current_step(lift_hdf5: Path, tmp_path: Path) -> None:
    path = _copy_with(lift_hdf5, tmp_path / "labelled.hdf5", labels=True)
    dm = RobomimicDataModule(str(path), frame_stack=4, seq_length=2, batch_size=5)  # with_instructions auto
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    assert len(batch["condition"]) == len(batch["next_action"]) == 5
    ds = dm.train_dataset
    one = ds.__getitems__([6])
    demo = ds.store.demo_name[ds.demo_ids[0]]
    assert one["condition"] == [f"{demo} cond 6 é"] and one["next_action"] == [f"{demo} next 6"]
    dm_off = RobomimicDataModule(str(path), with_instructions=False)
    dm_off.setup()
    assert "condition" not in dm_off.train_dataset.__getitems__([0])


class _TinyPolicy(pl.LightningModule):
    """Linear map from the current eef position to the current action; enough to checkpoint."""

    def __init__(self) -> None:
        super().__init__()
        self.net = torch.nn.Linear(3, 7)

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        return torch.nn.functional.mse_loss(self.net(batch["obs"]["robot0_eef_pos"][:, -1]), batch["actions"][:, -1])

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.01)


def _trainer(root: Path, steps: int) -> pl.Trainer:
    return pl.Trainer(max_steps=steps, default_root_dir=root, logger=False, enable_progress_bar=False,
                      enable_model_summary=False, limit_val_batches=0, accelerator="cpu", devices=1)


def test_stats_from_train_split_saved_in_checkpoint_and_restored(lift_hdf5: Path, tmp_path: Path) -> None:
    unmasked = tmp_path / "unmasked.hdf5"
    shutil.copy(lift_hdf5, unmasked)
    with h5py.File(unmasked, "a") as f:
        f.pop("mask", None)  # split 3:1 by seed, so the validation demo is certainly not empty
    dm = RobomimicDataModule(str(unmasked), frame_stack=2, batch_size=16, split_ratio=0.25)
    dm.setup()
    frames = dm.train_dataset.store.frame_range(dm.train_dataset.demo_ids)  # training demos only
    np.testing.assert_allclose(dm.stats["object"].mean, dm.train_dataset.store.obs["object"][frames].mean(0),
                               atol=1e-6)
    assert dm.stats.num_frames == len(frames) < len(dm.train_dataset.store.actions)

    trainer = _trainer(tmp_path, 2)
    trainer.fit(_TinyPolicy(), datamodule=dm)
    ckpt_path = tmp_path / "model.ckpt"
    trainer.save_checkpoint(ckpt_path)
    ckpt = torch.load(ckpt_path, weights_only=True)
    saved = ckpt["RobomimicDataModule"]
    assert NormalizationStats.from_dict(saved["stats"]) == dm.stats
    assert saved["shape_meta"]["action_dim"] == 7 and saved["env_args"]["env_name"] == "Lift"

    # Resume on a file whose actions differ: the checkpoint's statistics win over recomputing.
    shifted = tmp_path / "shifted.hdf5"
    shutil.copy(unmasked, shifted)
    with h5py.File(shifted, "a") as f:
        for grp in f["data"].values():
            grp["actions"][...] = grp["actions"][()] + 5.0
    dm2 = RobomimicDataModule(str(shifted), frame_stack=2, batch_size=16, split_ratio=0.25)
    _trainer(tmp_path, 3).fit(_TinyPolicy(), datamodule=dm2, ckpt_path=ckpt_path)
    assert dm2.stats == dm.stats and dm2.shape_meta == dm.shape_meta


def test_prepare_data_collects_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "lift.hdf5"
    from guides_pl.data.validate import DatasetError
    from guides_pl.envs import CollectingDataModule

    dm = CollectingDataModule(str(path), frame_stack=2, split_ratio=0.0,
                              collect_if_missing={"task": "Lift", "n_episodes": 1, "seed": 0, "workers": 1})
    dm.prepare_data()
    assert path.is_file()
    dm.setup()
    assert len(dm.train_dataset) > 0 and dm.val_dataset is None and dm.val_dataloader() == []
    try:  # the data layer alone never collects
        RobomimicDataModule(str(tmp_path / "other.hdf5")).prepare_data()
    except DatasetError as err:
        assert "other.hdf5" in str(err) and "no such file" in str(err)
    else:
        raise AssertionError("a missing file was not refused")
    assert not (tmp_path / "other.hdf5").exists()


class _RecordingPolicy(_TinyPolicy):
    def __init__(self, seen: list) -> None:
        super().__init__()
        self.seen = seen

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        self.seen.append(batch["actions"].clone())
        return super().training_step(batch, batch_idx)


def test_mid_epoch_resume_sees_the_same_batches(lift_hdf5: Path, tmp_path: Path) -> None:
    """Killed after step 3 of an epoch, a resumed run gets exactly the batches an uninterrupted one got."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    def run(steps: int, root: Path, ckpt: Path | None = None) -> list:
        seen: list = []
        dm = RobomimicDataModule(str(lift_hdf5), frame_stack=2, batch_size=32, seed=7)
        trainer = _trainer(root, steps)
        trainer.callbacks.append(ModelCheckpoint(dirpath=root, every_n_train_steps=1, save_top_k=-1,
                                                 filename="{step}"))
        trainer.fit(_RecordingPolicy(seen), datamodule=dm, ckpt_path=ckpt)
        return seen

    dm = RobomimicDataModule(str(lift_hdf5), frame_stack=2, batch_size=32)
    dm.setup()
    per_epoch = len(dm.train_dataloader())
    assert per_epoch > 3, "the file must give more than 3 batches per epoch for a mid-epoch resume"
    total = per_epoch + 2  # crosses an epoch boundary after the resume
    full = run(total, tmp_path / "full")
    resumed = run(total, tmp_path / "resumed", ckpt=tmp_path / "full" / "step=3.ckpt")
    assert len(resumed) == total - 3
    for a, b in zip(full[3:], resumed, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.equal(full[0], full[per_epoch])  # epochs are shuffled differently
