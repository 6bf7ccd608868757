"""`guides-pl collect` options checked before anything starts (issue 33.6) and its workers capped
at the work there is and the usable cores (33.8): `--workers 5 --episodes 1` started 11 processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from guides_pl.cli import main
from guides_pl.envs.collect_cli import cap_workers, usable_cores


@pytest.mark.parametrize("args, says", [
    (["--image-size", "100000"], "--image-size 100000: must be between 4 and 512 pixels"),
    (["--image-size", "0"], "--image-size 0"),
    (["--episodes", "0"], "--episodes 0: must be >= 1"),
    (["--episodes", "-3"], "--episodes -3"),
    (["--workers", "0"], "--workers 0: must be >= 1"),
    (["--horizon", "0"], "--horizon 0: must be >= 1"),
    (["--valid-fraction", "1.5"], "--valid-fraction 1.5"),
    (["--variety", "nan"], "--variety nan"),
    (["--variety", "-1"], "--variety -1.0"),
])
def test_out_of_range_options_are_refused_before_anything_runs(tmp_path, capsys, args, says):
    out = tmp_path / "demos.hdf5"
    argv = ["collect", "--task", "Lift", "--episodes", "2", "--out", str(out), "--no-cache", "--no-progress", *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_workers_are_capped_at_the_work_and_the_cores():
    assert cap_workers(5, work=1, cores=16) == (1, "--workers 5 capped to 1 (1 episode to collect); --force-workers keeps 5")
    assert cap_workers(8, work=50, cores=2)[0] == 2 and "2 usable cores" in cap_workers(8, work=50, cores=2)[1]
    assert cap_workers(4, work=3, cores=2) == (2, "--workers 4 capped to 2 (3 episodes to collect, 2 usable cores); "
                                                   "--force-workers keeps 4")
    assert cap_workers(2, work=10, cores=4) == (2, None)
    assert cap_workers(5, work=1, force=True, cores=1) == (5, None)
    assert 1 <= usable_cores() <= (os.cpu_count() or 1)


def _workers_peak(proc: subprocess.Popen, timeout: float) -> int:
    """The most multiprocessing children (spawned workers, their resource tracker) seen at once
    (a library's short-lived probe subprocess is not one)."""
    import psutil

    parent, peak, t0 = psutil.Process(proc.pid), 0, time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        n = 0
        try:
            for child in parent.children(recursive=True):
                try:
                    n += "multiprocessing" in " ".join(child.cmdline())
                except psutil.Error:
                    pass
        except psutil.NoSuchProcess:
            break
        peak = max(peak, n)
        time.sleep(0.05)
    return peak


def test_five_workers_for_one_episode_start_no_pool(tmp_path):
    """The issue's command: one episode is collected in the command's own process, no worker
    processes are spawned, and the line says why."""
    out = tmp_path / "lift.hdf5"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-m", "guides_pl.cli", "collect", "--task", "Lift", "--episodes", "1",
                             "--workers", "5", "--no-cache", "--no-progress", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    peak = _workers_peak(proc, timeout=300)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert peak == 0 and out.is_file()
    assert "--workers 5 capped to 1 (1 episode to collect" in stderr
