"""Can a retrieved example change the Instructor's answer? Measured on held-out labeled frames,
before any rollout is spent (issue 34, item 2).

On each file's held-out demos the Instructor answers alone; then the same frames are re-prompted
three ways:

* ``right``: k examples whose phase verb is the label's, from the training demos' pairs, nearest
  to the Instructor's own condition and the label (an oracle retrieval that is always right);
* ``wrong``: k examples with another verb, nearest to the Instructor's own condition (a
  misleading retrieval);
* ``retrieved``: the Reflector's own loop (diagnosis by its LLM, a query from it, top-k from an
  execution log seeded with the training demos' pairs as `guides-pl memory seed` seeds one), on every frame whose confidence is below 1; an unparseable re-answer is not kept there
  (the Reflector's rule), so its "right after" and confidences are those of the answer kept.

For each arm, on frames where the Instructor alone is wrong and on those where it is right: how
many got examples, how often the re-prompt's answer parses, how often the answer is right after, how often it follows the first example's
verb, how often it changed, and the mean confidence before and after. "Right" is the phase verb
of the Next Action equal to the label's (as `val/verb_acc` and the Reflector's calibration).
"""

from __future__ import annotations

import math
import tempfile
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.instructor.dataset import split_demos
from guides_pl.instructor.labelers import action_verb
from guides_pl.instructor.prompt import format_examples_text
from guides_pl.instructor.retrieval_aug import ExamplePool
from guides_pl.reflector.calibrate import held_out_frames
from guides_pl.reflector.memory.seed import demo_pairs, demo_samples, seed_pairs

__all__ = ["ARMS", "format_frames", "measure_frames", "training_pool"]

ARMS = ("right", "wrong", "retrieved")


def _training_samples(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The labeled steps of each file's training demos (the complement of its held-out ones)."""
    return [s for p in paths for s in demo_samples(p, split_demos(p)[0])]


def training_pool(paths: Sequence[str | Path]) -> ExamplePool:
    """The (condition, action) pairs of each file's training demos (the complement of its held-out ones)."""
    return ExamplePool(_training_samples(paths))


def _mean(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None and not math.isnan(x)]
    return float(np.mean(xs)) if xs else None


def _share(flags: list[bool]) -> float | None:
    return float(np.mean(flags)) if flags else None


def _summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """rows: one per re-prompted frame with `right_after`, `followed`, `changed`, `conf_before`, `conf_after`."""
    return {"n": len(rows), "parsed_after": _share([r["parsed_after"] for r in rows]),
            "right_after": _share([r["right_after"] for r in rows]),
            "followed": _share([r["followed"] for r in rows]), "changed": _share([r["changed"] for r in rows]),
            "conf_before": _mean([r["conf_before"] for r in rows]), "conf_after": _mean([r["conf_after"] for r in rows])}


def _row(frame: dict[str, Any], before: Any, after: Any, examples: Sequence[tuple[str, str]],
         parsed_after: bool | None = None) -> dict[str, Any]:
    """`after` is the answer kept; `parsed_after` whether the re-prompt's own answer parsed (default `after.parsed`)."""
    label, first = action_verb(frame["next_action"]), action_verb(examples[0][1])
    verb = action_verb(after.next_action)
    return {"right_after": verb is not None and verb == label, "followed": verb is not None and verb == first,
            "changed": after.next_action.strip() != before.next_action.strip(),
            "conf_before": before.confidence, "conf_after": after.confidence,
            "example_right": first == label, "parsed_after": bool(after.parsed if parsed_after is None else parsed_after)}


def measure_frames(instructor: Any, paths: Sequence[str | Path], k: int = 2, camera: str | None = "agentview",
                   stride: int = 1, max_frames: int | None = None, batch_size: int = 16, llm: Any = None,
                   embedder: Any = None, seed: int = 0) -> dict[str, Any]:
    """The table's numbers (see the module docstring) as a dict; `format_frames` prints it.

    Args:
        instructor: has `generate(images, states, tasks, extra_context=None, batch_size=...)`.
        paths: labeled HDF5 files (`guides-pl label` output).
        llm: the Reflector's diagnosis backend for the `retrieved` arm (default: the template).
        embedder: the execution log's embedder (default: the packaged sentence encoder).
    """
    from guides_pl.reflector.loop import Reflector
    from guides_pl.reflector.memory import ExecutionLog

    frames = held_out_frames(paths, split="valid", camera=camera, stride=stride, max_frames=max_frames)
    samples = _training_samples(paths)
    pool = ExamplePool(samples)
    images, states, tasks = [f["image"] for f in frames], [f["state"] for f in frames], [f["task"] for f in frames]
    plain = instructor.generate(images, states, tasks, batch_size=batch_size)
    alone = [action_verb(o.next_action) is not None and action_verb(o.next_action) == action_verb(f["next_action"])
             for o, f in zip(plain, frames, strict=True)]
    rng = np.random.default_rng(seed)
    per_arm: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for kind in ("right", "wrong"):
        ex = [pool.examples(kind, o.condition, f["next_action"], f["task"], k, None, rng)
              for o, f in zip(plain, frames, strict=True)]
        idx = [i for i, e in enumerate(ex) if e]
        outs = instructor.generate([images[i] for i in idx], [states[i] for i in idx], [tasks[i] for i in idx],
                                   extra_context=[format_examples_text(ex[i]) for i in idx], batch_size=batch_size)
        per_arm[kind] = [(i, _row(frames[i], plain[i], o, ex[i])) for i, o in zip(idx, outs, strict=True)]

    with tempfile.TemporaryDirectory(prefix="guides-pl-frames-") as tmp:
        if embedder is None:
            from guides_pl.reflector.embed import SentenceEncoder

            embedder = SentenceEncoder()
        log = ExecutionLog(Path(tmp) / "log.sqlite", embedder=embedder)
        # the pool's pairs, stored as `guides-pl memory seed` stores them (under the frames' own task text)
        seed_pairs(log, demo_pairs(samples))
        refl = Reflector(instructor, log, llm=llm, tau=1.0, k=k, run_id="frames")
        refl.events = deque()  # one event per reflected frame, all kept
        after, _ = refl.reflect(images, states, tasks, plain)
        pending = [i for i, o in enumerate(plain) if refl.trigger(o.confidence)]
        events = list(refl.events)
        per_arm["retrieved"] = [(i, _row(frames[i], plain[i], after[i], [tuple(e[:2]) for e in ev["examples"]],
                                         ev.get("parsed_after")))
                                for i, ev in zip(pending, events, strict=True) if ev["examples"]]
        diagnosis_by = refl.llm.name
        log.close()

    result: dict[str, Any] = {"frames": len(frames), "alone_right": int(sum(alone)), "alone_wrong": int(len(alone) - sum(alone)),
                              "alone_conf": _mean([o.confidence for o in plain]), "k": k, "diagnosis_by": diagnosis_by,
                              "pool_pairs": len(pool), "arms": {}}
    for arm in ARMS:
        rows = per_arm[arm]
        entry = {"alone_wrong": _summarize([r for i, r in rows if not alone[i]]),
                 "alone_right": _summarize([r for i, r in rows if alone[i]])}
        if arm == "retrieved":  # how often the log's top example was right, and what a wrong one did
            entry["example_right"] = _share([r["example_right"] for _, r in rows])
            entry["wrong_example"] = _summarize([r for _, r in rows if not r["example_right"]])
        result["arms"][arm] = entry
    return result


def format_frames(result: dict[str, Any]) -> str:
    """A markdown table of `measure_frames`' result."""
    def pct(x: float | None) -> str:
        return "–" if x is None else f"{100 * x:.1f}%"

    def num(x: float | None) -> str:
        return "–" if x is None else f"{x:.3f}"

    lines = [f"{result['frames']} held-out frames; the Instructor alone is right on {result['alone_right']} and wrong "
             f"on {result['alone_wrong']} (mean confidence {num(result['alone_conf'])}); k = {result['k']}; "
             f"retrieved arm's diagnosis by {result['diagnosis_by']}; pool of {result['pool_pairs']} training pairs.",
             "", "| examples | frames (Instructor alone) | re-prompted | re-answer parsed | right after | followed 1st example "
             "| changed | conf before | conf after |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for arm in ARMS:
        entry = result["arms"][arm]
        subsets = [("alone wrong", entry["alone_wrong"]), ("alone right", entry["alone_right"])]
        if arm == "retrieved":
            subsets.append(("top example wrong", entry["wrong_example"]))
        for name, s in subsets:
            lines.append(f"| {arm} | {name} | {s['n']} | {pct(s['parsed_after'])} | {pct(s['right_after'])} | {pct(s['followed'])} | "
                         f"{pct(s['changed'])} | {num(s['conf_before'])} | {num(s['conf_after'])} |")
    if "example_right" in result["arms"]["retrieved"]:
        lines += ["", f"Retrieved arm: the log's top example had the label's verb on "
                      f"{pct(result['arms']['retrieved']['example_right'])} of re-prompted frames."]
    return "\n".join(lines)
