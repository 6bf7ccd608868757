"""Two `guides-pl experiment` runs into one folder: both trained every arm (no lock). Each arm
stage now holds a lock on its folder, so the second run waits and then reuses what the first
one made. Two real processes on a tiny config."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from payloads import control_experiment

from guides_pl.experiments.cache import stage_lock


def _config(tmp_path: Path, base_ckpt: Path, labeled: Path) -> Path:
    doc = control_experiment("locked", base_ckpt, labeled, tmp_path / "runs")
    path = tmp_path / "locked.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _wait_for(paths: list[Path], text: str, procs: list[subprocess.Popen], timeout_s: float = 300.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if all(text in p.read_text() for p in paths):
            return
        if any(proc.poll() is not None for proc in procs):
            break
        time.sleep(0.5)
    pytest.fail("both runs did not reach the arm's lock: " + " | ".join(p.read_text()[-2000:] for p in paths))


@pytest.mark.slow
def test_two_concurrent_runs_train_an_arm_once(tiny_guides_ckpt: tuple[Path, Path], tmp_path: Path) -> None:
    guides_ckpt, labeled = tiny_guides_ckpt
    cfg = _config(tmp_path, guides_ckpt.parent / "base.ckpt", labeled)
    arm = tmp_path / "runs" / "locked" / "control" / "seed_0"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GUIDES_PL_DEBUG": "1"}
    logs = [tmp_path / "first.log", tmp_path / "second.log"]
    # this test holds the arm's lock first, so both runs are seen waiting on it: a real overlap,
    # whatever the machine's speed
    with stage_lock(arm / ".train.lock", "test"):
        procs = [subprocess.Popen([sys.executable, "-m", "guides_pl.cli", "experiment", "--config", str(cfg),
                                   "--skip-rollouts"], stdout=subprocess.DEVNULL, stderr=log.open("w"), env=env)
                 for log in logs]
        _wait_for(logs, "waiting for it", procs)
    rcs = [proc.wait(timeout=600) for proc in procs]
    assert rcs == [0, 0], [log.read_text()[-3000:] for log in logs]
    # one training run (one CSV logger version), the other run reused its checkpoint
    assert sorted(p.name for p in (arm / "logs").iterdir()) == ["version_0"]
    assert sum("not retrained" in log.read_text() for log in logs) == 1
    assert (arm / "final.ckpt").is_file() and not list(arm.glob("*.stale-*"))


def test_the_lock_is_exclusive_and_released(tmp_path: Path) -> None:
    """A second holder waits until the first lets go; a holder that dies leaves no stale lock."""
    import fcntl

    path = tmp_path / "arm" / ".train.lock"
    with stage_lock(path, "first"):
        with path.open("a+b") as other:
            with pytest.raises(BlockingIOError):
                fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
    with path.open("a+b") as other:
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released: taken at once
    code = f"from pathlib import Path; from guides_pl.experiments.cache import stage_lock\n" \
           f"import os\nwith stage_lock(Path({str(path)!r}), 'x'):\n    os._exit(9)\n"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 9
    with stage_lock(path, "after a killed holder"):
        pass
