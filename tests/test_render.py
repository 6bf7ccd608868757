"""`guides-pl render`: camera images rendered from a file's states are the images collection
with that camera recorded for the same states."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from guides_pl import cli
from guides_pl.data.validate import DatasetError, validate_file
from guides_pl.envs.factory import default_env_args
from guides_pl.envs.render_cli import render_file

KEY = "agentview_image"


def _low_dim_copy(src: Path, dst: Path) -> Path:
    """`src` (collected with a 32x32 agentview camera) as a low-dim collection would have written
    it: no image keys, env_args without cameras."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for demo in f["data"]:
            for group in ("obs", "next_obs"):
                del f[f"data/{demo}/{group}/{KEY}"]
        f["data"].attrs["env_args"] = json.dumps(default_env_args("Lift"))
    return dst


@pytest.fixture(scope="module")
def rendered(lift_hdf5_images: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("render")
    low = _low_dim_copy(lift_hdf5_images, root / "low.hdf5")
    out = root / "rendered.hdf5"
    assert cli.main(["render", "--data", str(low), "--out", str(out), "--cameras", "agentview",
                     "--image-size", "32", "--quiet"]) == 0
    return low, out


@pytest.mark.slow
def test_rendered_images_are_the_collected_ones(lift_hdf5_images, rendered):
    """Tolerances (measured on two Lift demos, 32x32): frames 0..N-1 differ from collection's in
    0.02-0.03% of their pixels (the kinematics of a step are recomputed, not replayed); the last
    next_obs replays the last action from the last state (robomimic's way), with solver and
    controller state the file does not hold: mean |diff| 1-2.6 of 255, <= 5.3% of pixels off by > 16."""
    low, out = rendered
    with h5py.File(lift_hdf5_images, "r") as ref, h5py.File(out, "r") as got:
        assert sorted(ref["data"]) == sorted(got["data"])
        for demo in ref["data"]:
            want, have = ref[f"data/{demo}/obs/{KEY}"][()], got[f"data/{demo}/obs/{KEY}"][()]
            assert have.dtype == np.uint8 and have.shape == want.shape
            np.testing.assert_array_equal(have[0], want[0], err_msg=f"{demo}: obs/{KEY}[0] (after a reset)")
            assert (have != want).any(-1).mean() <= 1e-3, (demo, (have != want).any(-1).mean())
            want_next, have_next = ref[f"data/{demo}/next_obs/{KEY}"][()], got[f"data/{demo}/next_obs/{KEY}"][()]
            np.testing.assert_array_equal(have_next[:-1], have[1:], err_msg=f"{demo}: next_obs is obs shifted")
            diff = np.abs(have_next[-1].astype(int) - want_next[-1].astype(int))
            assert diff.mean() < 4.0 and (diff > 16).mean() < 0.10, (demo, diff.mean(), (diff > 16).mean())
            # the rest of the file is untouched
            for key in ref[f"data/{demo}/obs"]:
                if key != KEY:
                    np.testing.assert_array_equal(got[f"data/{demo}/obs/{key}"][()], ref[f"data/{demo}/obs/{key}"][()])
        kwargs = json.loads(got["data"].attrs["env_args"])["env_kwargs"]
        assert kwargs["use_camera_obs"] and kwargs["camera_names"] == ["agentview"] and kwargs["camera_heights"] == 32
    with h5py.File(low, "r") as f:  # --out leaves the input alone
        assert all(KEY not in f[f"data/{d}/obs"] for d in f["data"])
    validate_file(out, rgb_keys=[KEY])  # what an Instructor's data module asks of it


@pytest.mark.slow
def test_rendering_again_leaves_the_file_alone(rendered):
    _, out = rendered
    before = out.stat().st_mtime_ns
    assert cli.main(["render", "--data", str(out), "--cameras", "agentview", "--image-size", "32", "--quiet"]) == 0
    assert out.stat().st_mtime_ns == before
    assert not list(out.parent.glob(f".{out.name}.*"))  # no temp file left behind


def test_a_file_without_states_is_one_clear_error(lift_hdf5, tmp_path, capsys):
    bad = tmp_path / "no_states.hdf5"
    shutil.copy(lift_hdf5, bad)
    with h5py.File(bad, "r+") as f:
        del f["data/demo_1/states"]
    with pytest.raises(DatasetError, match="demo_1/states"):
        render_file(bad, ["agentview"], 32, progress=False)
    capsys.readouterr()
    assert cli.main(["render", "--data", str(bad), "--cameras", "agentview", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_states.hdf5" in err[0] and "states" in err[0], err
    with h5py.File(bad, "r") as f:  # nothing was written
        assert all(KEY not in f[f"data/{d}/obs"] for d in f["data"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["no_states.hdf5"]


def test_an_unknown_camera_is_one_clear_error(lift_hdf5, tmp_path, capsys):
    assert cli.main(["render", "--data", str(lift_hdf5), "--out", str(tmp_path / "x.hdf5"), "--cameras", "nope",
                     "--image-size", "8", "--quiet"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("guides-pl render")]
    assert len(err) == 1 and "'nope'" in err[0] and "agentview" in err[0], err
    assert not (tmp_path / "x.hdf5").exists()
