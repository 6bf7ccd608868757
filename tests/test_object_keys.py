"""The named object observables: in the env, in collected files, and split out of a robomimic-style
`object` by `guides-pl object-keys` (for a partly blind policy)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from guides_pl.cli import main as cli_main
from guides_pl.envs.factory import make_env
from guides_pl.envs.object_keys import add_object_keys, object_layout

LIFT_NAMES = ["cube_pos", "cube_quat", "gripper_to_cube_pos"]


def _strip_named(src: Path, dst: Path) -> Path:
    """A copy of `src` as robomimic writes it: only the whole `object`."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for demo in f["data"]:
            for group in ("obs", "next_obs"):
                for name in LIFT_NAMES:
                    if name in f[f"data/{demo}/{group}"]:
                        del f[f"data/{demo}/{group}/{name}"]
    return dst


def test_env_gives_the_named_parts_of_object() -> None:
    env = make_env({"env_name": "Stack", "type": 1, "env_kwargs": {}}, seed=3)
    try:
        obs = env.reset(seed=3)
        layout = object_layout(env.env_args)
        assert list(layout)[:2] == ["cubeA_pos", "cubeA_quat"]
        for name, (a, b) in layout.items():
            np.testing.assert_array_equal(obs[name], obs["object"][a:b])
        assert obs["cubeA_pos"].shape == (3,) and not np.allclose(obs["cubeA_pos"], obs["cubeB_pos"])
    finally:
        env.close()


def test_split_matches_the_env_on_replayed_states(lift_hdf5: Path, tmp_path: Path) -> None:
    path = _strip_named(lift_hdf5, tmp_path / "robomimic_style.hdf5")
    assert cli_main(["object-keys", "--data", str(path)]) == 0
    with h5py.File(path, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        obs = f["data/demo_0/obs"]
        assert set(LIFT_NAMES) <= set(obs)
        states = f["data/demo_0/states"][()]
        parts = {n: obs[n][()] for n in LIFT_NAMES}
        np.testing.assert_array_equal(np.concatenate([parts[n] for n in LIFT_NAMES], axis=1), obs["object"][()])
        nxt = f["data/demo_0/next_obs/cube_pos"][()]
        np.testing.assert_array_equal(nxt[:-1], parts["cube_pos"][1:])
    env = make_env(env_args)
    try:
        for t in (0, len(states) // 2, len(states) - 1):
            live = env.reset_to(states[t])
            for n in LIFT_NAMES:
                # a replayed state's sensors differ from the recorded ones by < 1 mm (robomimic's too)
                np.testing.assert_allclose(parts[n][t], live[n], atol=1e-3)
    finally:
        env.close()


def test_only_the_asked_keys_and_idempotent(lift_hdf5: Path, tmp_path: Path) -> None:
    path = _strip_named(lift_hdf5, tmp_path / "some.hdf5")
    assert add_object_keys(path, ["cube_pos"]) == ["cube_pos"]
    with h5py.File(path, "r") as f:
        assert "cube_pos" in f["data/demo_0/obs"] and "cube_quat" not in f["data/demo_0/obs"]
        before = f["data/demo_0/obs/cube_pos"][()]
    inode = path.stat().st_ino
    add_object_keys(path, ["cube_pos"])
    assert path.stat().st_ino == inode  # nothing to write: the file is not copied and renamed
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["data/demo_0/obs/cube_pos"][()], before)


def test_bad_inputs_name_the_file_and_leave_it_whole(lift_hdf5: Path, tmp_path: Path) -> None:
    path = _strip_named(lift_hdf5, tmp_path / "bad.hdf5")
    original = path.read_bytes()
    with pytest.raises(ValueError, match=r"bad\.hdf5.*no object observable \['cubeA_pos'\]"):
        add_object_keys(path, ["cubeA_pos"])
    with h5py.File(path, "r+") as f:  # an `object` of another width: not written by this env
        obs = f["data/demo_1/obs"]
        wide = np.concatenate([obs["object"][()], np.zeros((obs["object"].shape[0], 2))], axis=1)
        del obs["object"]
        obs.create_dataset("object", data=wide)
    edited = path.read_bytes()
    with pytest.raises(ValueError, match=r"bad\.hdf5: data/demo_1/obs/object has 12 values per step"):
        add_object_keys(path)
    assert path.read_bytes() == edited != original
    assert not list(tmp_path.glob(".bad.hdf5.*"))
