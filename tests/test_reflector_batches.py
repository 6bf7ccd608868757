"""Episodes in successive batches on one execution log, in a real Lift env with the shipped GUIDES
policy and tiny Instructor: a successful episode's pairs enter the log (capped, with the batch as
provenance) before the next batch, whose Reflector retrieves from it; the per-batch rows, the
trace and the plot are written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guides_pl.experiments.reflector_batches import plot_batches, run_batches
from guides_pl.reflector.memory import ExecutionLog

FILES = Path(__file__).parents[1] / "model_zoo" / "files"
GUIDED = {"source": "instructor", "gate": "phi", "seed": 0,
          "instructor": {"checkpoint": str(FILES / "lift-instructor-tiny.tar.gz"), "camera": "agentview"}}


def test_log_grows_from_successes_across_batches(tmp_path: Path) -> None:
    store, trace = tmp_path / "log.sqlite", tmp_path / "trace.jsonl"
    refl = {"store": str(store), "tau": 1.0, "k": 2, "embedder": "hashing", "max_records": 4, "trace": str(trace)}
    summary = run_batches(str(FILES / "lift-bct-guides.ckpt"), refl, GUIDED, batches=2, episodes_per_batch=1,
                          horizon=200, n_workers=0, out=tmp_path / "out")
    b0, b1 = summary["rows"]
    assert (b0["episodes"], b1["episodes"]) == (1, 1) and b0["episode_indices"] == [0] and b1["episode_indices"] == [1]
    assert b0["successes"] == 1 and not b0["errors"]  # the shipped policy lifts the cube (20/20 on its card)
    assert b0["log_records_before"] == 0 < b0["log_records_after"] <= 4  # the success entered the log, capped
    assert b1["log_records_before"] == b0["log_records_after"]
    assert b0["triggered"] == b0["instructor_queries"] > 0  # tau 1: every answer reflects
    records = list(ExecutionLog(store, read_only=True, embedder=None).records())
    assert records and {r.run_id for r in records} <= {"batches-b0", "batches-b1"}
    assert any(r.run_id == "batches-b0" and r.step is not None for r in records)
    lines = [json.loads(x) for x in trace.read_text().splitlines()]
    assert lines and all(x["diagnosis_is_template"] for x in lines)
    assert any(x["examples"] for x in lines if x["run_id"] == "batches-b1")  # batch 1 retrieved batch 0's pairs
    saved = json.loads((tmp_path / "out" / "batches.json").read_text())
    assert [r["batch"] for r in saved["rows"]] == [0, 1]
    assert Path(saved["plot"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_arguments_fail_before_any_episode(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="batches"):
        run_batches("none.ckpt", {"store": str(tmp_path / "s.sqlite")}, GUIDED, batches=0, episodes_per_batch=1,
                    horizon=10)
    with pytest.raises(ValueError, match="unknown Reflector field"):
        run_batches("none.ckpt", {"store": str(tmp_path / "s.sqlite"), "tua": 1}, GUIDED, batches=1,
                    episodes_per_batch=1, horizon=10)
    png = plot_batches([{"batch": 0, "episodes": 2, "success_rate": 0.5, "log_records_before": 0},
                        {"batch": 1, "episodes": 2, "success_rate": None, "log_records_before": 3}], tmp_path / "p.png")
    assert png.read_bytes()[:4] == b"\x89PNG"
