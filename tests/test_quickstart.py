"""The README's main job, end to end at the smallest scale: collect → label → base → Instructor →
experiment (base / control / GUIDES on the same seeds) → table + PNG."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.slow
def test_quickstart_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from guides_pl.quickstart import main

    out = tmp_path / "qs"
    argv = ["--out", str(out), "--demos", "3", "--base-epochs", "1", "--instructor-epochs", "1",
            "--episodes", "2", "--horizon", "30", "--workers", "1"]
    assert main(argv) == 0
    res = out / "experiments" / "quickstart"
    assert (res / "results.png").stat().st_size > 0
    report = json.loads((res / "results.json").read_text())
    text = json.dumps(report)
    for arm in ("base", "control", "guides"):
        assert f'"{arm}"' in text
    assert (out / "base" / "checkpoints" / "last.ckpt").is_file()
    # a second run reuses every finished step instead of redoing it
    done = [out / "lift.hdf5", out / "base" / "checkpoints" / "last.ckpt", out / "instructor" / "guides_pl_instructor.json"]
    stamps = {p: p.stat().st_mtime_ns for p in done}
    capsys.readouterr()
    assert main(argv) == 0
    block = capsys.readouterr().out.split("quickstart steps (wall clock):")[1].split("  total")[0]
    steps = [line.split()[0] for line in block.strip().splitlines()]
    assert steps == ["experiment"], steps  # collect, label, fit (base, Instructor) skipped
    assert {p: p.stat().st_mtime_ns for p in done} == stamps
    again = json.loads((res / "results.json").read_text())
    assert [r["outcomes"] for r in again["rows"]] == [r["outcomes"] for r in report["rows"]]
