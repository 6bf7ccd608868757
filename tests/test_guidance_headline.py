"""The across-experiment headline table: gains, intervals, means, files and bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from guides_pl.cli import main
from guides_pl.experiments.experiment_report import wilson_interval
from guides_pl.experiments.headline import difference_interval, summarize
from guides_pl.experiments.inputs import load_results


def _row(arm: str, successes: int, episodes: int = 50) -> dict:
    return {"arm": arm, "successes": successes, "episodes": episodes, "success_rate": successes / episodes,
            "success_ci95": list(wilson_interval(successes, episodes)), "epochs": 5}


def _report(name: str, base: int, control: int, guides: int, reflector: int | None = None) -> dict:
    rows = [_row("base", base), _row("control", control), _row("guides", guides)]
    if reflector is not None:
        rows.append(_row("guides_reflector", reflector))
    return {"name": name, "description": "", "seeds": [0], "rows": rows}


def test_difference_interval_matches_the_normal_approximation() -> None:
    d, lo, hi = difference_interval(32, 50, 26, 50)
    half = 1.959963984540054 * math.sqrt(0.64 * 0.36 / 50 + 0.52 * 0.48 / 50)
    assert d == pytest.approx(0.12) and lo == pytest.approx(0.12 - half) and hi == pytest.approx(0.12 + half)
    assert all(math.isnan(x) for x in difference_interval(1, 0, 1, 5))


def test_summary_means_over_experiments_with_both_arms() -> None:
    reports = [_report("lift", 18, 26, 32, reflector=20), _report("door", 15, 20, 18),
               {"name": "half", "rows": [_row("base", 10)]}]  # no control/GUIDES: listed, not averaged
    s = summarize(reports)
    assert [r["experiment"] for r in s["rows"]] == ["lift", "door", "half"]
    assert s["n_experiments_in_mean"] == 2
    assert s["mean_absolute_gain"] == pytest.approx((0.12 + (-0.04)) / 2)
    assert s["mean_relative_gain"] == pytest.approx(((0.64 / 0.52 - 1) + (0.36 / 0.40 - 1)) / 2)
    assert s["rows"][0]["reflector"]["successes"] == 20 and s["rows"][1]["reflector"] is None
    assert s["rows"][2]["gain"] is None


def test_cli_writes_json_markdown_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paths = []
    for rep in (_report("lift_guides_vs_control", 18, 26, 32), _report("door_guides_vs_control", 15, 20, 25)):
        p = tmp_path / rep["name"] / "results.json"
        p.parent.mkdir()
        p.write_text(json.dumps(rep))
        paths.append(str(p))
    assert main(["analyze", "headline", *paths, "--out", str(tmp_path / "out" / "headline")]) == 0
    out = capsys.readouterr().out
    assert "+12 pts" in out and "+10 pts" in out and "+11.0 points absolute" in out
    written = json.loads((tmp_path / "out" / "headline.json").read_text())
    assert written["n_experiments_in_mean"] == 2
    assert (tmp_path / "out" / "headline.png").stat().st_size > 1000
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["headline.json", "headline.md", "headline.png"]


def test_bad_results_files_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    norows = tmp_path / "norows.json"
    norows.write_text(json.dumps({"name": "x"}))
    with pytest.raises(ValueError, match="bad.json: not JSON"):
        load_results([bad])
    with pytest.raises(ValueError, match="norows.json: field 'rows' missing"):
        load_results([norows])
    assert main(["analyze", "headline", str(tmp_path / "missing.json")]) == 2
    assert "missing.json: no such results file" in capsys.readouterr().err
