"""The Reflector loop on a real (tiny, briefly trained) Instructor and the packaged sentence encoder.

The tiny Llava is trained for a few steps to answer pair A for the plain prompt and pair B when
the prompt carries retrieved examples, so the test can see the second run use the first run's
log: run 1 (empty log) triggers but has nothing to retrieve and stores A; run 2 retrieves A,
re-prompts, gets B, and stores it as a reflector-refined pair.
"""

from __future__ import annotations

import logging
import socket
from pathlib import Path

import numpy as np
import pytest
import torch

from guides_pl.instructor.inference import Instructor
from guides_pl.instructor.prompt import build_messages, format_answer
from guides_pl.reflector.embed import SentenceEncoder
from guides_pl.reflector.llm import OpenAICompatibleLLM, TemplateLLM
from guides_pl.reflector.loop import Reflector, ReflectorStats, format_examples
from guides_pl.reflector.memory import ExecutionLog, Record

TASK = "Lift the cube."
A = ("The gripper is open above the cube.", "Lower the gripper to the cube.")
B = ("The gripper is open around the cube.", "Close the gripper to grasp the cube.")
IMAGE = np.full((32, 32, 3), 128, np.uint8)
STATES = [{"robot0_eef_pos": np.array([0.0, 0.0, z]), "robot0_gripper_qpos": np.array([0.04, -0.04])}
          for z in (1.0, 1.05, 1.1)]


@pytest.fixture(scope="module")
def instructor(fit_tiny_instructor) -> Instructor:
    torch.manual_seed(0)
    ctx = format_examples([Record(0, TASK, *A, "instructor", None, None, None, 0.0, 0.0, 1)])
    msgs = [build_messages(TASK, s) for s in STATES] + [build_messages(TASK, s, extra_context=ctx) for s in STATES]
    return fit_tiny_instructor([" ".join(A + B)], msgs, [IMAGE] * 6, [format_answer(*A)] * 3 + [format_answer(*B)] * 3)


def _episode(reflector: Reflector) -> list:
    return [reflector.generate([IMAGE], [s], [TASK])[0] for s in STATES]


def test_log_grows_across_two_runs_and_second_run_uses_it(instructor: Instructor, tmp_path: Path) -> None:
    store = tmp_path / "memory.sqlite"
    encoder = SentenceEncoder()
    out = instructor.generate([IMAGE], STATES[:1], [TASK])[0]
    assert out.parsed and (out.condition, out.next_action) == A and 0.0 < out.confidence < 1.0
    tau = min(0.999, out.confidence + 0.04)  # the plain answer is "unsure"

    run1 = Reflector(instructor, ExecutionLog(store, embedder=encoder), tau=tau, k=3, run_id="run-1")
    outs = _episode(run1)
    assert [(o.condition, o.next_action) for o in outs] == [A] * 3
    s1 = run1.stats.summary()
    assert s1["triggered"] == 3 and s1["reprompted"] == 0 and s1["no_examples"] == 3
    rep = run1.end_episode(success=True)
    assert (rep.added, rep.merged) == (1, 2)
    run1.memory.close()

    log2 = ExecutionLog(store, embedder=encoder)  # a later run reopens the same store
    assert len(log2) == 1
    run2 = Reflector(instructor, log2, tau=tau, k=3, run_id="run-2")
    outs = _episode(run2)
    assert [(o.condition, o.next_action) for o in outs] == [B] * 3
    ev = run2.events[0]
    assert ev["examples"][0][:2] == A and ev["examples"][0][3] == "run-1" and ev["query"].endswith("?")
    s2 = run2.stats.summary()
    assert s2["triggered"] == 3 and s2["reprompted"] == 3 and s2["conf_after"] is not None
    assert s2["extra_time_per_step_s"] > 0 and s2["trigger_rate"] == 1.0
    run2.end_episode(success=True)
    recs = {(r.condition, r.action): r for r in log2.records(TASK)}
    assert len(recs) == 2 and recs[B].source == "reflector" and recs[B].run_id == "run-2"
    assert recs[A].source == "instructor" and recs[A].count == 3 and recs[A].step == 0 and recs[B].step == 0

    run3 = Reflector(instructor, log2, tau=tau, run_id="run-3")  # failed episodes are not remembered
    _episode(run3)
    run3.end_episode(success=False)
    assert len(log2) == 2
    merged = ReflectorStats().merge(run2.stats).merge(run3.stats)
    assert merged.summary()["steps"] == 6


def test_confident_answers_are_left_alone(instructor: Instructor, tmp_path: Path) -> None:
    from guides_pl.reflector.embed import HashingEmbedder

    reflector = Reflector(instructor, ExecutionLog(tmp_path / "m.sqlite", embedder=HashingEmbedder()), tau=0.05)
    outs = _episode(reflector)
    assert all(o.next_action == A[1] for o in outs)
    assert reflector.stats.summary()["triggered"] == 0 and reflector.stats.extra_time_s == 0.0


def test_unreachable_endpoint_falls_back_to_template(instructor: Instructor, tmp_path: Path,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    from guides_pl.reflector.embed import HashingEmbedder

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = ExecutionLog(tmp_path / "m.sqlite", embedder=HashingEmbedder())
    log.add(TASK, *A)
    dead = OpenAICompatibleLLM(f"http://127.0.0.1:{port}/v1", "some-model", timeout_s=1, max_retries=0)
    reflector = Reflector(instructor, log, llm=dead, tau=0.999)
    with caplog.at_level(logging.WARNING):
        out = reflector.generate([IMAGE], STATES[:1], [TASK])[0]
    assert "unreachable" in caplog.text and "falling back to template (deterministic fallback" in caplog.text
    assert reflector.events[0]["query"] == TemplateLLM().diagnose(
        instructor.generate([IMAGE], STATES[:1], [TASK])[0].chain_of_thought, TASK)
    assert (out.condition, out.next_action) == B  # retrieval and re-prompt still happened


def test_later_iterations_retrieve_fresh_examples(instructor: Instructor, tmp_path: Path) -> None:
    from guides_pl.reflector.embed import HashingEmbedder

    log = ExecutionLog(tmp_path / "m.sqlite", embedder=HashingEmbedder())
    log.add(TASK, *A)
    log.add(TASK, "The cube is held above the table.", "Lift the cube higher.")
    reflector = Reflector(instructor, log, tau=0.999, k=1, max_iterations=3)
    reflector.generate([IMAGE], STATES[:1], [TASK])
    shown = [ev["examples"] for ev in reflector.events]
    assert len(shown) == 3 and len(shown[0]) == len(shown[1]) == 1 and shown[2] == []
    assert shown[0][0][:2] != shown[1][0][:2]
    s = reflector.stats.summary()
    assert s["triggered"] == 1 and s["reprompted"] == 2 and s["no_examples"] == 1
