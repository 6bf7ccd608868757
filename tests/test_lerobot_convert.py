"""LeRobot v3 datasets: `guides-pl convert` both ways on a collected Lift file (2 demos, 32×32
agentview), the v3 layout it writes, and LeRobotDataModule's windows, masks and normalization
against the robomimic path on the same demos."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

LOW = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
NEAR_LOSSLESS = ["--vcodec", "libx264", "--pix-fmt", "yuv444p", "--crf", "0"]


def _demo_arrays(path: Path) -> dict[str, dict[str, np.ndarray]]:
    with h5py.File(path, "r") as f:
        out = {}
        for name, demo in f["data"].items():
            arrays = {k: demo[k][()] for k in ("actions", "states", "rewards", "dones")}
            arrays.update({f"obs/{k}": demo["obs"][k][()] for k in demo["obs"]})
            arrays.update({f"next_obs/{k}": demo["next_obs"][k][()] for k in demo["next_obs"]})
            arrays["model_file"] = demo.attrs["model_file"]
            out[name] = arrays
        out["_attrs"] = {k: f["data"].attrs[k] for k in ("env_args", "task_description", "total")}
        out["_mask"] = {k: sorted(f["mask"][k][()].tolist()) for k in f["mask"]}
    return out


@pytest.fixture(scope="module")
def converted(lift_hdf5_images: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The collected file → LeRobot (AV1 as LeRobot encodes, and near-lossless x264) → HDF5."""
    from guides_pl.data.convert import main

    tmp = tmp_path_factory.mktemp("lerobot")
    paths = {"src": lift_hdf5_images}
    for tag, opts in (("av1", []), ("x264", NEAR_LOSSLESS)):
        assert main(["--src", str(lift_hdf5_images), "--dst", str(tmp / tag), *opts]) == 0
        assert main(["--src", str(tmp / tag), "--dst", str(tmp / f"{tag}.hdf5")]) == 0
        paths[tag], paths[f"{tag}.hdf5"] = tmp / tag, tmp / f"{tag}.hdf5"
    return paths


@pytest.mark.parametrize("tag,max_err,mean_err", [("x264", 2, 1.0), ("av1", 255, 4.0)])
def test_convert_round_trips(converted: dict[str, Path], tag: str, max_err: int, mean_err: float) -> None:
    """HDF5 → LeRobot → HDF5: low-dim obs, actions, states, rewards, dones, MJCF, env_args, task and
    the train/valid mask come back exactly (dtype kept); next_obs exactly but its last step (rebuilt
    from obs); images within the codec's error (measured on 3 collected Lift demos: near-lossless x264
    max 2, mean 0.40; AV1 CRF 30, LeRobot's default, max 107, mean 2.3 per uint8 pixel)."""
    src, back = _demo_arrays(converted["src"]), _demo_arrays(converted[f"{tag}.hdf5"])
    assert back["_attrs"]["env_args"] == src["_attrs"]["env_args"]
    assert back["_attrs"]["task_description"] == src["_attrs"]["task_description"]
    assert back["_mask"] == src["_mask"] and set(back) == set(src)
    worst, errs = 0, []
    for name in (n for n in src if not n.startswith("_")):
        for key, want in src[name].items():
            got = back[name][key]
            if key == "model_file":
                assert got == want
            elif key.endswith("_image"):
                assert got.dtype == np.uint8 and got.shape == want.shape
                if key.startswith("obs/"):
                    err = np.abs(got.astype(int) - want.astype(int))
                    worst, errs = max(worst, int(err.max())), [*errs, float(err.mean())]
            elif key.startswith("next_obs/"):
                assert np.array_equal(got[:-1], want[:-1]) and np.array_equal(got[-1], src[name]["obs/" + key[9:]][-1])
            else:
                assert got.dtype == want.dtype and np.array_equal(got, want), (name, key)
    assert worst <= max_err and errs and max(errs) <= mean_err


def test_writes_the_lerobot_v3_layout(converted: dict[str, Path]) -> None:
    import pyarrow.parquet as pq

    root = converted["av1"]
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20 and info["total_episodes"] == 2
    feats = info["features"]
    assert feats["observation.images.agentview"]["dtype"] == "video"
    assert feats["observation.images.agentview"]["info"]["video.codec"] == "libsvtav1"
    assert feats["action"]["shape"] == [7] and "observation.robot0_eef_pos" in feats
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert {"action", "timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(data.column_names)
    assert data.num_rows == info["total_frames"] and data.column("index").to_pylist() == list(range(data.num_rows))
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == [0, 1] and sum(e["length"] for e in eps) == data.num_rows
    assert eps[1]["videos/observation.images.agentview/from_timestamp"] == pytest.approx(eps[0]["length"] / 20)
    assert (root / "videos/observation.images.agentview/chunk-000/file-000.mp4").is_file()
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": eps[0]["tasks"][0]}]


def test_lerobot_datamodule_windows_equal_the_robomimic_path(converted: dict[str, Path], tmp_path: Path) -> None:
    """Same demos, same split: LeRobotDataModule gives the robomimic file's windows, pad masks and
    normalization statistics (low-dim exact; images within the near-lossless codec's error)."""
    from guides_pl.data.datamodule import RobomimicDataModule
    from guides_pl.data.lerobot_datamodule import LeRobotDataModule

    kw = {"obs_keys": LOW, "rgb_keys": ["agentview_image"], "frame_stack": 3, "seq_length": 2, "batch_size": 8}
    ours = LeRobotDataModule(str(converted["x264"]), cache_dir=str(tmp_path / "cache"), **kw)
    ref = RobomimicDataModule(str(converted["src"]), **kw)
    for dm in (ours, ref):
        dm.prepare_data()
        dm.setup("fit")
    assert ours.paths[0].is_file() and ours.paths[0].parent == tmp_path / "cache"
    assert ours.shape_meta == ref.shape_meta and ours.env_args == ref.env_args
    a, b = ours.stats.to_dict(), ref.stats.to_dict()
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    n = len(ref.train_dataset)
    assert len(ours.train_dataset) == n
    x, y = ours.train_dataset.__getitems__(list(range(n))), ref.train_dataset.__getitems__(list(range(n)))
    assert np.array_equal(x["pad_mask"], y["pad_mask"]) and np.array_equal(x["actions"], y["actions"])
    for key in LOW:
        assert np.array_equal(x["obs"][key], y["obs"][key])
    img = np.abs(x["obs"]["agentview_image"].astype(int) - y["obs"]["agentview_image"].astype(int))
    assert img.max() <= 2
    # converted once: a second module finds the cached file by the folder's content key
    again = LeRobotDataModule(str(converted["x264"]), cache_dir=str(tmp_path / "cache"), **kw)
    assert again.paths == ours.paths


def test_bad_lerobot_folders_name_the_file_and_field(converted: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    from guides_pl.data.convert import lerobot_to_hdf5
    from guides_pl.data.validate import DatasetError

    with pytest.raises(DatasetError, match=r"meta/info.json: missing"):
        lerobot_to_hdf5(tmp_path, tmp_path / "x.hdf5")
    bad = tmp_path / "old"
    shutil.copytree(converted["av1"], bad)
    info = json.loads((bad / "meta/info.json").read_text())
    (bad / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(DatasetError, match=r"field 'codebase_version' is 'v2.1'"):
        lerobot_to_hdf5(bad, tmp_path / "x.hdf5")
    (bad / "meta/info.json").write_text(json.dumps(info))
    (bad / "videos/observation.images.agentview/chunk-000/file-000.mp4").write_bytes(b"not a video")
    with pytest.raises(DatasetError, match=r"file-000.mp4: cannot be decoded"):
        lerobot_to_hdf5(bad, tmp_path / "x.hdf5")
    assert not (tmp_path / "x.hdf5").exists()


def test_the_shipped_lerobot_data_config_builds_on_a_converted_folder(converted: dict[str, Path]) -> None:
    """configs/data/lift_lerobot.yaml, with its root pointed at a real LeRobot folder, builds the
    LeRobotDataModule through jsonargparse as `fit --config` does."""
    import lightning.pytorch as pl
    from jsonargparse import ArgumentParser

    from guides_pl.data.lerobot_datamodule import LeRobotDataModule

    parser = ArgumentParser()
    parser.add_subclass_arguments(pl.LightningDataModule, "data")
    cfg = parser.parse_path(Path(__file__).parents[1] / "configs" / "data" / "lift_lerobot.yaml")
    cfg.data.init_args.root = str(converted["x264"])
    dm = parser.instantiate_classes(cfg).data
    assert isinstance(dm, LeRobotDataModule) and (dm.frame_stack, dm.seq_length) == (10, 1)
