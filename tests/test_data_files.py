"""Reading robomimic-written HDF5 files, and the bad-input rules of the data layer.

Files here are written the way robomimic's own tools write them: the group/dataset/attribute
layout of `robomimic/scripts/dataset_states_to_obs.py` (float64 obs, `next_obs` optional, gzip
optional, `env_args` = `json.dumps(env.serialize(), indent=4)`, no task description) and masks
written by robomimic's `split_train_val_from_hdf5` itself.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from guides_pl.data import DatasetError, RobomimicDataModule, validate_file
from guides_pl.data.schema import DEFAULT_LOW_DIM_KEYS
from guides_pl.data.validate import describe_task

LOW_DIM = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 10,
           "robot0_joint_pos_cos": 7, "robot0_joint_vel": 7}  # v0.1 low-dim files hold extra keys
ENV_META = {  # what robomimic's EnvRobosuite.serialize() returns (v0.1 files lack env_version)
    "env_name": "Lift",
    "env_version": "1.4.1",
    "type": 1,
    "env_kwargs": {"has_renderer": False, "has_offscreen_renderer": False, "ignore_done": True,
                   "use_object_obs": True, "use_camera_obs": False, "control_freq": 20,
                   "controller_configs": {"type": "OSC_POSE", "input_max": 1, "input_min": -1},
                   "robots": ["Panda"], "reward_shaping": False},
}


def synthetic_traj(n: int, rng: np.random.Generator, image: bool = False) -> dict:
    """A trajectory dict shaped like `extract_trajectory`'s output (robosuite obs are float64)."""
    obs = {k: rng.normal(size=(n + 1, d)) for k, d in LOW_DIM.items()}
    if image:
        obs["agentview_image"] = rng.integers(0, 256, size=(n + 1, 8, 8, 3), dtype=np.uint8)
    return {
        "obs": {k: v[:-1] for k, v in obs.items()},
        "next_obs": {k: v[1:] for k, v in obs.items()},
        "actions": rng.uniform(-1, 1, size=(n, 7)),
        "states": rng.normal(size=(n, 32)),
        "rewards": np.zeros(n),
        "dones": np.r_[np.zeros(n - 1, dtype=np.int64), 1],
        "model": "<mujoco model='lift'/>",
    }


def write_like_dataset_states_to_obs(path: Path, trajs: list[dict], env_meta: dict = ENV_META,
                                     compress: bool = False, exclude_next_obs: bool = False) -> Path:
    """The writing half of robomimic's `dataset_states_to_obs.py`, line for line."""
    f_out = h5py.File(path, "w")
    data_grp = f_out.create_group("data")
    total_samples = 0
    for ind, traj in enumerate(trajs):
        ep_data_grp = data_grp.create_group(f"demo_{ind}")
        for k in ("actions", "states", "rewards", "dones"):
            ep_data_grp.create_dataset(k, data=np.array(traj[k]))
        for k in traj["obs"]:
            kw = {"compression": "gzip"} if compress else {}
            ep_data_grp.create_dataset(f"obs/{k}", data=np.array(traj["obs"][k]), **kw)
            if not exclude_next_obs:
                ep_data_grp.create_dataset(f"next_obs/{k}", data=np.array(traj["next_obs"][k]), **kw)
        ep_data_grp.attrs["model_file"] = traj["model"]
        ep_data_grp.attrs["num_samples"] = traj["actions"].shape[0]
        total_samples += traj["actions"].shape[0]
    data_grp.attrs["total"] = total_samples
    data_grp.attrs["env_args"] = json.dumps(env_meta, indent=4)
    f_out.close()
    return path


def robomimic_split(path: Path, ratio: float = 0.25) -> None:
    """Masks written by robomimic's own script function (seeded as its __main__ does)."""
    from robomimic.scripts.split_train_val import split_train_val_from_hdf5

    np.random.seed(0)
    split_train_val_from_hdf5(str(path), val_ratio=ratio)


@pytest.fixture(scope="module")
def rm_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Five demos in robomimic's layout, masks by robomimic, one 8x8 camera."""
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("rm") / "low_dim.hdf5"
    write_like_dataset_states_to_obs(path, [synthetic_traj(n, rng, image=True) for n in (14, 9, 21, 6, 11)])
    robomimic_split(path)
    return path


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_loads_robomimic_written_file(rm_file: Path) -> None:
    with h5py.File(rm_file, "r") as f:
        train = sorted(x.decode() for x in f["mask/train"][()])
        valid = sorted(x.decode() for x in f["mask/valid"][()])
    dm = RobomimicDataModule(str(rm_file), frame_stack=3, seq_length=2, batch_size=4)
    dm.setup("fit")
    assert [dm.train_dataset.store.demo_name[i] for i in dm.train_dataset.demo_ids] == sorted(
        train, key=lambda d: int(d[5:]))
    assert sorted(dm.train_dataset.store.demo_name[i] for i in dm.val_dataset.demo_ids) == valid
    assert dm.task_descriptions == [describe_task("Lift")]  # robomimic writes no description
    assert dm.env_args == ENV_META
    assert dm.shape_meta["obs"] == {k: (LOW_DIM[k],) for k in DEFAULT_LOW_DIM_KEYS}
    batch = next(iter(dm.train_dataloader()))
    assert batch["obs"]["object"].dtype == torch.float32 and batch["obs"]["object"].shape == (4, 4, 10)
    assert batch["actions"].shape == (4, 4, 7)
    # Per-sample indexing (e.g. under ConcatDataset) collates to the same batch as __getitems__.
    from guides_pl.data import collate_windows

    ds = dm.train_dataset
    one_by_one, at_once = collate_windows([ds[3], ds[8]]), collate_windows(ds.__getitems__([3, 8]))
    for k, v in at_once["obs"].items():
        torch.testing.assert_close(one_by_one["obs"][k], v)
    assert one_by_one["task"] == at_once["task"] and torch.equal(one_by_one["pad_mask"], at_once["pad_mask"])


@pytest.mark.parametrize("fs,sl,pad_fs,pad_sl", [(10, 1, True, True), (2, 16, True, True), (3, 4, False, False)])
def test_windows_equal_robomimic_sequence_dataset(rm_file: Path, fs: int, sl: int, pad_fs: bool, pad_sl: bool) -> None:
    """Same windows, padding and pad masks as robomimic's SequenceDataset, sample for sample."""
    from robomimic.utils.dataset import SequenceDataset

    keys = ["robot0_eef_pos", "object", "agentview_image"]
    theirs = SequenceDataset(str(rm_file), obs_keys=keys, dataset_keys=("actions",), frame_stack=fs,
                             seq_length=sl, pad_frame_stack=pad_fs, pad_seq_length=pad_sl, get_pad_mask=True,
                             hdf5_cache_mode=None, load_next_obs=False, filter_by_attribute="train")
    dm = RobomimicDataModule(str(rm_file), obs_keys=keys, frame_stack=fs, seq_length=sl,
                             pad_frame_stack=pad_fs, pad_seq_length=pad_sl)
    dm.setup("fit")
    ours = dm.train_dataset
    assert len(ours) == len(theirs)
    batch = ours.__getitems__(list(range(len(ours))))
    for i in range(len(theirs)):
        ref = theirs[i]
        np.testing.assert_allclose(batch["actions"][i], ref["actions"], rtol=1e-6)
        np.testing.assert_array_equal(batch["pad_mask"][i], ref["pad_mask"][:, 0])
        np.testing.assert_allclose(batch["obs"]["object"][i], ref["obs"]["object"], rtol=1e-6)
        np.testing.assert_array_equal(batch["obs"]["agentview_image"][i], ref["obs"]["agentview_image"].transpose(0, 3, 1, 2))


@pytest.mark.parametrize("variant", ["v0.1", "no_next_obs_gzip", "no_masks"])
def test_robomimic_variants(tmp_path: Path, variant: str) -> None:
    rng = np.random.default_rng(1)
    trajs = [synthetic_traj(n, rng) for n in (8, 12, 10, 7, 9, 13, 5, 6, 10, 11)]
    meta = {k: v for k, v in ENV_META.items() if k != "env_version"} if variant == "v0.1" else ENV_META
    path = write_like_dataset_states_to_obs(tmp_path / "d.hdf5", trajs, meta, compress=variant != "v0.1",
                                            exclude_next_obs=variant == "no_next_obs_gzip")
    if variant != "no_masks":
        robomimic_split(path, 0.2)
    with h5py.File(path, "a") as f:  # extra attributes from other tools are tolerated
        f["data"].attrs["date"] = "2021-06-20"
        f["data/demo_0"].attrs["ep_meta"] = "{}"
    dm = RobomimicDataModule(str(path), frame_stack=2, seq_length=1, split_ratio=0.2, split_seed=3)
    dm.setup("fit")
    assert len(dm.train_dataset.demo_ids) == 8 and len(dm.val_dataset.demo_ids) == 2
    frames = dm.train_dataset.store.frame_range(dm.train_dataset.demo_ids)
    np.testing.assert_allclose(dm.stats.actions.mean, dm.train_dataset.store.actions[frames].mean(0), atol=1e-6)


def test_seeded_split_without_masks(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    path = write_like_dataset_states_to_obs(tmp_path / "d.hdf5", [synthetic_traj(6, rng) for _ in range(20)])

    def split(seed: int) -> tuple[list[str], list[str]]:
        dm = RobomimicDataModule(str(path), frame_stack=1, split_ratio=0.25, split_seed=seed)
        dm.setup()
        names = dm.train_dataset.store.demo_name
        return [names[i] for i in dm.train_dataset.demo_ids], [names[i] for i in dm.val_dataset.demo_ids]

    train, valid = split(0)
    assert len(valid) == 5 and not set(train) & set(valid) and len(train) + len(valid) == 20
    assert split(0) == (train, valid)
    assert split(1)[1] != valid


def test_reading_never_modifies_the_file(rm_file: Path) -> None:
    before = (sha256(rm_file), os.stat(rm_file).st_mtime_ns)
    for cache_mode in ("all", "none"):
        dm = RobomimicDataModule(str(rm_file), rgb_keys=["agentview_image"], frame_stack=2, cache_mode=cache_mode,
                                 batch_size=3)
        dm.setup()
        next(iter(dm.train_dataloader()))
        next(iter(dm.val_dataloader()))
    validate_file(rm_file, rgb_keys=["agentview_image"])
    assert (sha256(rm_file), os.stat(rm_file).st_mtime_ns) == before


def _break(f: h5py.File, case: str) -> tuple[str | None, str]:
    """Damage a copy of the file; return (demo, key) the error must name."""
    d = f["data/demo_1"]
    if case == "missing_obs_group":
        del d["obs"]
        return "demo_1", "obs"
    if case == "missing_obs_key":
        del d["obs/object"]
        return "demo_1", "obs/object"
    if case == "missing_actions":
        del d["actions"]
        return "demo_1", "actions"
    if case == "short_obs":
        x = d["obs/robot0_eef_pos"][()]
        del d["obs/robot0_eef_pos"]
        d["obs/robot0_eef_pos"] = x[:-1]
        return "demo_1", "obs/robot0_eef_pos"
    if case == "num_samples_mismatch":
        d.attrs["num_samples"] = d.attrs["num_samples"] + 3
        return "demo_1", "actions"
    if case == "nan_obs":
        d["obs/robot0_eef_quat"][4, 1] = np.nan
        return "demo_1", "obs/robot0_eef_quat"
    if case == "inf_actions":
        f["data/demo_2/actions"][0, 0] = np.inf
        return "demo_2", "actions"
    if case in ("image_dtype", "image_shape"):
        x = d["obs/agentview_image"][()]
        del d["obs/agentview_image"]
        d["obs/agentview_image"] = x.astype(np.float32) if case == "image_dtype" else x.transpose(0, 3, 1, 2)
        return "demo_1", "obs/agentview_image"
    if case == "object_dim_differs":
        x = d["obs/object"][()]
        del d["obs/object"]
        d["obs/object"] = np.concatenate([x, x[:, :4]], axis=1)
        return "demo_1", "obs/object"
    if case == "missing_env_args":
        del f["data"].attrs["env_args"]
        return None, "env_args"
    if case == "mask_names_unknown_demo":
        del f["mask/valid"]
        f["mask/valid"] = np.array(["demo_1", "demo_99"], dtype="S")
        return None, "mask/valid"
    raise AssertionError(case)


BAD_CASES = ["missing_obs_group", "missing_obs_key", "missing_actions", "short_obs", "num_samples_mismatch",
             "nan_obs", "inf_actions", "image_dtype", "image_shape", "object_dim_differs", "missing_env_args",
             "mask_names_unknown_demo"]


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_raises_one_error_naming_file_demo_key(rm_file: Path, tmp_path: Path, case: str) -> None:
    path = tmp_path / f"{case}.hdf5"
    shutil.copy(rm_file, path)
    with h5py.File(path, "a") as f:
        demo, key = _break(f, case)
    before = sha256(path)
    rgb = ["agentview_image"]
    for load in (
        lambda: validate_file(path, rgb_keys=rgb),
        lambda: RobomimicDataModule(str(path), rgb_keys=rgb, train_filter_key=None, valid_filter_key=None).setup(),
        lambda: RobomimicDataModule(str(path), rgb_keys=rgb, cache_mode="none").setup(),
    ):
        with pytest.raises(DatasetError) as info:
            load()
        msg = str(info.value)
        assert str(path) in msg and key in msg, msg
        if demo is not None and not (case == "mask_names_unknown_demo"):
            assert f"data/{demo}/" in msg, msg
        assert isinstance(info.value, ValueError) and info.value.file == str(path)
        assert "\n" not in msg  # one line
        assert str(pickle.loads(pickle.dumps(info.value))) == msg  # survives worker processes
    assert sha256(path) == before


def test_not_an_hdf5_file_and_missing_file(tmp_path: Path, rm_file: Path) -> None:
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(rm_file.read_bytes()[:2000])
    with pytest.raises(DatasetError, match="truncated.hdf5"):
        RobomimicDataModule(str(truncated)).setup()
    with pytest.raises(DatasetError, match="nope.hdf5: no such file"):
        dm = RobomimicDataModule(str(tmp_path / "nope.hdf5"))
        dm.prepare_data()


def test_unknown_filter_key_and_required_instructions(rm_file: Path) -> None:
    with pytest.raises(DatasetError, match="no filter key '20_percent'.*'train'"):
        RobomimicDataModule(str(rm_file), train_filter_key="20_percent").setup()
    with pytest.raises(DatasetError, match="instructions"):
        RobomimicDataModule(str(rm_file), with_instructions=True).setup()


def test_filter_key_semantics(rm_file: Path, tmp_path: Path) -> None:
    """train_filter_key=None trains on every demo except the validation ones; a missing valid key warns."""
    dm = RobomimicDataModule(str(rm_file), train_filter_key=None, frame_stack=1)
    dm.setup()
    names = dm.train_dataset.store.demo_name
    train = {names[i] for i in dm.train_dataset.demo_ids}
    valid = {names[i] for i in dm.val_dataset.demo_ids}
    assert train | valid == {f"demo_{i}" for i in range(5)} and not train & valid
    only_train = tmp_path / "only_train.hdf5"
    shutil.copy(rm_file, only_train)
    with h5py.File(only_train, "a") as f:
        del f["mask/valid"]
    with pytest.warns(UserWarning, match="no filter key 'valid'"):
        dm = RobomimicDataModule(str(only_train), frame_stack=1)
        dm.setup()
    assert dm.val_dataset is None and dm.val_dataloader() == []
