"""Issue 31 item 4: `experiment` printed every log line twice: robosuite, Lightning,
huggingface_hub and torchmetrics log through their own handler and still propagate to the root,
where `logging.basicConfig` printed each record again. The commands' log setup
(`guides_pl.progress.configure_cli_logging`) prints each record once."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import logging
from guides_pl.experiments.experiment_cli import main
assert main(["--config", "no-such-experiment.yaml"]) == 2   # the command's log setup runs first
import lightning.pytorch, robosuite, torchmetrics   # each attaches its own handler on import
for name in ("robosuite_logs", "lightning.pytorch.trainer", "torchmetrics", "guides_pl.experiments.experiment"):
    logging.getLogger(name).warning("probe from %s", name)
"""


def test_experiment_logs_each_line_once(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl"}
    run = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=300,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    for name in ("robosuite_logs", "lightning.pytorch.trainer", "torchmetrics", "guides_pl.experiments.experiment"):
        assert run.stderr.count(f"probe from {name}") == 1, run.stderr[-3000:]
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert len(lines) == len(set(lines))
