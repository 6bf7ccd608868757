"""Guidance in the loop: a GUIDES checkpoint through `guides-pl evaluate` records the query rate
and the time spent in the instruction source."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def guided_ckpt(tiny_guides_ckpt: tuple[Path, Path]) -> tuple[Path, Path]:
    return tiny_guides_ckpt


@pytest.mark.slow
def test_guided_evaluate_records_query_rate_and_instructor_time(guided_ckpt, tmp_path: Path, capsys) -> None:
    from guides_pl.evaluation.evaluate_cli import main

    ckpt, labeled = guided_ckpt
    out = tmp_path / "eval"
    argv = ["--ckpt", str(ckpt), "--guidance", "oracle", "--labels", str(labeled), "--gate", "phi",
            "--tau-sim", "0.95", "--episodes", "2", "--workers", "1", "--horizon", "15", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert "Lift" in capsys.readouterr().out
    run = json.loads((out / "result.json").read_text())["runs"][0]
    assert run["policy"]["entry"] == "guided" and run["policy"]["options"]["source"] == "oracle"
    for e in run["episodes"]:
        assert e["length"] == 15 and e["reason"] == "horizon", e["reason"]
        g = e["guidance"]
        assert 1 <= g["instructor_queries"] <= 15 and g["query_rate"] == pytest.approx(g["instructor_queries"] / 15)
        assert e["time_instructor_s"] == g["instructor_time_s"] > 0
    s = run["summary"]
    assert 0 < s["guidance"]["query_rate"] <= 1 and s["time_per_step_ms"]["instructor"] > 0

    # Guidance options on a base checkpoint are a usage error, not a silent base rollout.
    base = ckpt.with_name("base.ckpt")
    assert main(["--ckpt", str(base), "--guidance", "oracle", "--episodes", "1", "--out", str(tmp_path / "x")]) == 2
    assert "need a GUIDES checkpoint" in capsys.readouterr().err
