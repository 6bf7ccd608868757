"""The Reflector's execution record: each step of the loop (thinking -> diagnosis -> query ->
examples -> new answer) lands in the trace, with the template named as a template and the local
causal-LM path running the same loop; the log's cap holds after successful episodes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from guides_pl.instructor.inference import Instructor
from guides_pl.instructor.prompt import build_messages, format_answer
from guides_pl.reflector.embed import HashingEmbedder
from guides_pl.reflector.llm import LocalLLM, TemplateLLM
from guides_pl.reflector.loop import Reflector, ReflectorConfig, format_examples
from guides_pl.reflector.memory import ExecutionLog, Record

TASK = "Lift the cube."
A = ("The gripper is open above the cube.", "Lower the gripper to the cube.")
B = ("The gripper is open around the cube.", "Close the gripper to grasp the cube.")
IMAGE = np.full((32, 32, 3), 128, np.uint8)
STATES = [{"robot0_eef_pos": np.array([0.0, 0.0, z]), "robot0_gripper_qpos": np.array([0.04, -0.04])}
          for z in (1.0, 1.05)]


@pytest.fixture(scope="module")
def instructor(fit_tiny_instructor) -> Instructor:
    """Answers A to the plain prompt and B when the prompt carries an example."""
    torch.manual_seed(0)
    ctx = format_examples([Record(0, TASK, *A, "instructor", None, None, None, 0.0, 0.0, 1)])
    msgs = [build_messages(TASK, s) for s in STATES] + [build_messages(TASK, s, extra_context=ctx) for s in STATES]
    return fit_tiny_instructor([" ".join(A + B)], msgs, [IMAGE] * 4, [format_answer(*A)] * 2 + [format_answer(*B)] * 2)


def _store_with_a(path: Path) -> ExecutionLog:
    log = ExecutionLog(path, embedder=HashingEmbedder())
    log.add(TASK, *A, run_id="seed-demos")
    return log


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_trace_records_every_step_and_says_the_template_is_a_template(instructor: Instructor, tmp_path: Path) -> None:
    trace = tmp_path / "trace.jsonl"
    refl = Reflector(instructor, _store_with_a(tmp_path / "m.sqlite"), tau=1.0, k=1, run_id="r1", trace=trace)
    out = refl.generate([IMAGE], STATES[:1], [TASK])[0]
    assert (out.condition, out.next_action) == B  # the example changed the answer
    (rec,) = _lines(trace)
    assert rec["diagnosis_is_template"] is True and "template" in rec["diagnosis_by"]
    assert rec["thinking"] and A[0].rstrip(".") in rec["thinking"]  # the Instructor's own reasoning went in
    assert rec["diagnosis"] == rec["query"] == TemplateLLM().diagnose(rec["thinking"], TASK)
    assert [tuple(e[:2]) for e in rec["examples"]] == [A] and rec["examples"][0][3] == "seed-demos"
    assert tuple(rec["answer_before"]) == A and tuple(rec["answer_after"]) == B and rec["replaced"] is True
    assert 0.0 < rec["conf_before"] < 1.0 and 0.0 < rec["conf_after"] <= 1.0 and rec["run_id"] == "r1"
    assert refl.stats.summary()["changed"] == 1


def test_local_causal_lm_runs_the_same_loop(instructor: Instructor, tmp_path: Path) -> None:
    trace = tmp_path / "trace.jsonl"
    llm = LocalLLM.tiny(seed=0)
    refl = Reflector(instructor, _store_with_a(tmp_path / "m.sqlite"), llm=llm, tau=1.0, k=1, trace=trace)
    refl.generate([IMAGE], STATES[:1], [TASK])
    (rec,) = _lines(trace)
    # a random tiny LM writes some words; the record says which backend wrote the query
    if rec["diagnosis"].strip():
        assert rec["diagnosis_by"] == llm.name and rec["diagnosis_is_template"] is False
        assert rec["query"] == rec["diagnosis"]
    else:
        assert rec["diagnosis_is_template"] is True
    assert rec["examples"] and rec["answer_after"] is not None


def test_no_examples_still_leaves_a_record(instructor: Instructor, tmp_path: Path) -> None:
    trace = tmp_path / "trace.jsonl"
    refl = Reflector(instructor, ExecutionLog(tmp_path / "m.sqlite", embedder=HashingEmbedder()), tau=1.0, trace=trace)
    refl.generate([IMAGE], STATES[:1], [TASK])
    (rec,) = _lines(trace)
    assert rec["examples"] == [] and "answer_after" not in rec and refl.stats.no_examples == 1


def test_log_cap_holds_after_successful_episodes(instructor: Instructor, tmp_path: Path) -> None:
    log = ExecutionLog(tmp_path / "m.sqlite", embedder=HashingEmbedder())
    log.add(TASK, "The gripper is closed.", "Lift the cube.", run_id="oldest")
    log.add(TASK, *B, run_id="older")
    refl = Reflector(instructor, log, tau=0.0, max_records=2, run_id="capped")  # tau 0: never reflects
    refl.generate([IMAGE], STATES[:1], [TASK])
    refl.end_episode(False)  # a failure stores nothing and prunes nothing
    assert len(log) == 2
    for s in STATES:
        refl.generate([IMAGE], [s], [TASK])
    rep = refl.end_episode(True, episode=7)
    assert (rep.added, rep.merged, rep.pruned) == (1, 1, 1)  # A twice: one record, count 2
    recs = {r.run_id: r for r in log.records()}
    assert set(recs) == {"older", "capped"}  # the least recently seen went
    a = recs["capped"]
    assert (a.condition, a.action, a.source, a.episode, a.step, a.count) == (*A, "instructor", 7, 0, 2)
    with pytest.raises(ValueError, match="max_records"):
        Reflector(instructor, log, max_records=0)
    cfg = ReflectorConfig.load({"store": str(tmp_path / "c.sqlite"), "max_records": 5, "trace": str(tmp_path / "t"),
                                "embedder": "hashing"})
    built = cfg.build(instructor)
    assert built.max_records == 5 and built.trace == str(tmp_path / "t")
