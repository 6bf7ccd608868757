"""The atomic writer (`guides_pl.atomic`): the old file survives a failed or killed write, no temp
file stays behind (a killed writer's is removed by the next writer), data and rename are synced."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from guides_pl.atomic import _host, remove_stale_temps, temp_path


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

    from guides_pl.atomic import atomic_output, atomic_write_bytes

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

    from guides_pl.atomic import atomic_edit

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


ROOT = Path(__file__).resolve().parents[1]
SLOW_WRITER = """
import sys, time
from guides_pl.atomic import atomic_output
with atomic_output(sys.argv[1]) as tmp, open(tmp, "wb") as f:
    while True:  # a writer that never finishes: killed mid-write
        f.write(b"new" * 1000)
        f.flush()
        time.sleep(0.01)
"""


def test_a_writer_killed_mid_write_leaves_the_old_file(tmp_path: Path) -> None:
    from guides_pl.atomic import atomic_write_bytes

    target = tmp_path / "report.json"
    atomic_write_bytes(target, b"old")
    proc = subprocess.Popen([sys.executable, "-c", SLOW_WRITER, str(target)], env={**os.environ, "PYTHONPATH": str(ROOT)})
    tmp = tmp_path / f".report.json.write-{_host()}-{proc.pid}.tmp"
    deadline = time.monotonic() + 60
    while not (tmp.exists() and tmp.stat().st_size > 0):  # it is writing
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert target.read_bytes() == b"old"
    assert tmp.exists()  # a killed writer cannot clean up: the next writer of the target does
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_a_failed_rename_leaves_no_temp_file(tmp_path: Path) -> None:
    from guides_pl.atomic import atomic_output

    target = tmp_path / "out"
    target.mkdir()
    (target / "keep").write_bytes(b"old")  # a non-empty folder: the rename over it fails
    with pytest.raises(OSError), atomic_output(target) as tmp:
        tmp.write_bytes(b"new")
    assert (target / "keep").read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.skipif(shutil.which("strace") is None or sys.platform != "linux", reason="needs strace (Linux)")
def test_the_file_is_synced_before_the_rename_and_the_folder_after(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "t.bin"
    log = tmp_path / "strace.txt"
    code = f"from guides_pl.atomic import atomic_write_bytes; atomic_write_bytes({str(target)!r}, b'abc')"
    run = subprocess.run(["strace", "-f", "-e", "trace=openat,fsync,rename,renameat,renameat2", "-o", str(log),
                          sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=120)
    if run.returncode != 0 and "ptrace" in run.stderr:
        pytest.skip(f"strace cannot trace here: {run.stderr.strip()[:200]}")
    assert run.returncode == 0, run.stderr
    calls = [line.split(None, 1)[1] for line in log.read_text().splitlines() if str(tmp_path) in line or "fsync(" in line]
    calls = calls[next(i for i, c in enumerate(calls) if ".t.bin.write-" in c):]  # from the temp file's creation on
    fds: dict[str, str] = {}  # fd -> path, as opened
    synced: list[str] = []
    renamed_at = None
    for c in calls:
        if m := re.match(r'openat\(AT_FDCWD, "([^"]+)", .*\) = (\d+)', c):
            fds[m[2]] = m[1]
        elif m := re.match(r"fsync\((\d+)\)\s+= 0", c):
            synced.append(fds.get(m[1], "?"))
        elif c.startswith("rename") and str(target) in c:
            renamed_at = len(synced)
    assert renamed_at is not None, calls
    assert any(".t.bin.write-" in p for p in synced[:renamed_at]), synced  # the data, before the rename
    assert str(target.parent) in synced[renamed_at:], synced  # the folder entry, after it
    assert target.read_bytes() == b"abc"
