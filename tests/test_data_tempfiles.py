"""Temp files of atomic writers: a killed writer's file is removed by the next writer, only then."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from guides_pl.data.tempfiles import _host, remove_stale_temps, temp_path


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid  # exited and reaped: no process has this pid (until reused)


def test_stale_temp_of_a_dead_writer_is_removed_live_and_foreign_ones_kept(tmp_path: Path) -> None:
    target = tmp_path / "lift.hdf5"
    dead = tmp_path / f".lift.hdf5.partial-{_host()}-{_dead_pid()}.tmp"
    live = tmp_path / f".lift.hdf5.partial-{_host()}-{os.getppid()}.tmp"  # our parent runs
    mine = temp_path(target, "partial")
    other_host = tmp_path / f".lift.hdf5.partial-{_host()}x-{_dead_pid()}.tmp"
    other_tag = tmp_path / f".lift.hdf5.labels-{_host()}-{_dead_pid()}.tmp"
    other_target = tmp_path / f".can.hdf5.partial-{_host()}-{_dead_pid()}.tmp"
    for p in (dead, live, mine, other_host, other_tag, other_target):
        p.write_bytes(b"x")
    assert mine.name == f".lift.hdf5.partial-{_host()}-{os.getpid()}.tmp"

    assert remove_stale_temps(target, "partial") == [dead]
    assert not dead.exists()
    assert all(p.exists() for p in (live, mine, other_host, other_tag, other_target))


def test_writer_cleans_what_a_killed_writer_left(tmp_path: Path) -> None:
    import numpy as np

    from guides_pl.data.hdf5_writer import RobomimicWriter

    target = tmp_path / "lift.hdf5"
    stale = tmp_path / f".lift.hdf5.partial-{_host()}-{_dead_pid()}.tmp"
    stale.write_bytes(b"half a dataset")
    with RobomimicWriter(target, env_args={"env_name": "Lift", "type": 1, "env_kwargs": {}}, task_description="lift") as w:
        obs = {"robot0_eef_pos": np.zeros((3, 3), np.float32)}
        w.add_demo(np.zeros((3, 7), np.float32), obs, obs, np.zeros((3, 5)), np.zeros(3), np.zeros(3))
        w.close(valid_fraction=0.0)
    assert target.is_file() and not stale.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lift.hdf5"]


def test_atomic_output_replaces_on_success_keeps_the_old_file_on_error(tmp_path: Path) -> None:
    import pytest

    from guides_pl.data.tempfiles import atomic_output, atomic_write_bytes

    target = tmp_path / "results.png"
    atomic_write_bytes(target, b"old")
    stale = tmp_path / f".results.png.write-{_host()}-{_dead_pid()}.tmp.png"  # a killed savefig
    stale.write_bytes(b"half")
    with pytest.raises(RuntimeError), atomic_output(target, suffix=".png") as tmp:
        assert tmp.name.endswith(".tmp.png")  # writers that pick the format from the name
        tmp.write_bytes(b"partial")
        raise RuntimeError("writer failed")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.png"]  # partial and stale gone
    with atomic_output(target, suffix=".png") as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["results.png"]


def test_atomic_edit_keeps_the_file_whole_on_error_and_replaces_it_on_success(tmp_path: Path) -> None:
    import h5py
    import pytest

    from guides_pl.data.tempfiles import atomic_edit

    target = tmp_path / "d.hdf5"
    with h5py.File(target, "w") as f:
        f.attrs["v"] = 1
    before = target.read_bytes()
    with pytest.raises(RuntimeError), atomic_edit(target, "labels") as tmp, h5py.File(tmp, "r+") as f:
        f.attrs["v"] = 2
        raise RuntimeError("killed mid-edit")
    assert target.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["d.hdf5"]
    with atomic_edit(target, "labels") as tmp, h5py.File(tmp, "r+") as f:
        f.attrs["v"] = 3
    with h5py.File(target, "r") as f:
        assert f.attrs["v"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.hdf5"]
