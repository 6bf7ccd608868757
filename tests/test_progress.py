"""The one progress bar (`guides_pl.progress`): sane in logs (stderr not a terminal), live on a terminal."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = """
from guides_pl.progress import ProgressBar
with ProgressBar("label (vlm:[m])", 4, unit="demos") as bar:
    for _ in range(4):
        bar.advance()
with ProgressBar("model.ckpt", 2048, bytes_=True, transient=True, initial=1024) as bar:
    bar.advance(1024)
with ProgressBar("only on a terminal", 2, enabled=None) as bar:
    bar.advance(2)
with ProgressBar("off", 2, enabled=False) as bar:
    bar.advance(2)
print("result on stdout")
"""


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "100", "TERM": "xterm"}


def test_not_a_terminal_gives_one_final_line_per_bar() -> None:
    run = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=_env(), timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout == "result on stdout\n"  # bars never touch stdout
    lines = run.stderr.splitlines()
    # no redraws, no escape codes; the transient bar and the terminal-only bar print nothing
    assert "\r" not in run.stderr and "\x1b" not in run.stderr
    assert len(lines) == 1 and lines[0].startswith("label (vlm:[m]) ") and lines[0].rstrip().endswith("4/4 demos 0:00:00")


def test_a_terminal_gets_the_live_bars() -> None:
    master, slave = pty.openpty()
    try:
        proc = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, stderr=slave, env=_env())
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed its end
                break
            if not data:
                break
            chunks.append(data)
        assert proc.wait(timeout=60) == 0 and proc.stdout is not None and proc.stdout.read() == b"result on stdout\n"
    finally:
        os.close(master)
    tty = b"".join(chunks).decode()
    assert "\x1b[" in tty  # drawn in place with terminal control codes
    for shown in ("label (vlm:[m])", "4/4", "model.ckpt", "only on a terminal"):
        assert shown in tty
    assert "off" not in tty.replace("offset", "")
