"""Seed an execution log with the (condition, action) pairs of labeled robomimic demos.

A Reflector arm's log starts empty, so it has nothing to retrieve until successful episodes fill
it. Seeding puts the demos' labels in first: for every parsed step of the chosen demos, the
label's `condition` and `next_action` (the text the Instructor was trained to emit, so the same
text its answers carry at rollout time), deduplicated, stored through
:meth:`ExecutionLog.add_many` (the store's own exact + near-duplicate folding) with source "demo"
and provenance: run id `seed:<file name>:sha256=<hex>:<demo key>`, episode = the demo's index,
step = the frame.

The pairs go under the task text the rollout's Reflector queries with when `same_task_only` is
on: a guided policy asks its Instructor (and so the Reflector) with the policy checkpoint's
`task_descriptions[0]`, which the policy's data module read from the file as
:func:`~guides_pl.data.validate.read_file_meta` does (the `task_description` attribute, else the
env name's description); :func:`rollout_task` returns the same.

Seeding is idempotent: each seeded (file content, task, demo selection) is marked in the store's
`meta` table in the same transaction as its records, and a marked one is skipped (its records'
counts are not bumped either). Reading and checking every file happens before the store is
touched; all records and marks of one call are one transaction, so a failure leaves the store as
it was.

`frames.training_pool` and the frame-level measurement read the same pairs through
:func:`demo_samples` / :func:`demo_pairs`.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.data import schema
from guides_pl.data.validate import DatasetError, FileMeta, open_readonly, read_file_meta
from guides_pl.reflector.embed import pair_text
from guides_pl.reflector.memory.schema import AddReport, read_meta
from guides_pl.reflector.memory.store import ExecutionLog

__all__ = ["DemoPair", "SeedPlan", "SeedReport", "demo_pairs", "demo_samples", "plan_seed", "rollout_task",
           "seed_log", "seed_pairs"]

SOURCE = "demo"
MARK_PREFIX = "seed:"
LABEL_FIELDS = (schema.KEY_CONDITION, schema.KEY_NEXT_ACTION, schema.KEY_PARSED)


@dataclass(frozen=True)
class DemoPair:
    """One distinct labeled pair and where it first occurs."""

    task: str
    condition: str
    action: str
    file: str
    demo: str
    step: int


def rollout_task(path: str | os.PathLike[str]) -> str:
    """The task text a rollout on this file's task passes to the Reflector (see the module docstring)."""
    with open_readonly(path) as f:
        return read_file_meta(f, path).task_description


def _select(meta: FileMeta, filter_key: str | None, max_demos: int | None) -> list[str]:
    """`mask/<filter_key>` (file order) or every demo; then the first `max_demos` (as the policy's
    data module's `max_train_demos` takes them)."""
    if filter_key is None:
        demos = list(meta.demos)
    elif filter_key not in meta.masks:
        have = f"file has {sorted(meta.masks)}" if meta.masks else "file has no mask group"
        raise DatasetError(f"no filter key '{filter_key}' ({have})", file=meta.path,
                           key=f"{schema.MASK_GROUP}/{filter_key}")
    else:
        demos = list(meta.masks[filter_key])
    return demos[:max_demos] if max_demos is not None else demos


def _check_labels(path: str | os.PathLike[str], demos: Sequence[str]) -> None:
    """Every demo has `instructions/{condition, next_action, parsed}`, else DatasetError naming the field."""
    with open_readonly(path) as f:
        for name in demos:
            g = f[schema.DATA_GROUP].get(name)
            if g is None:
                raise DatasetError("no such demo (listed by the filter key)", file=path, demo=name)
            ig = g.get(schema.INSTRUCTIONS_GROUP)
            if ig is None:
                raise DatasetError(f"no labels; run `guides-pl label --data {path}` first", file=path, demo=name,
                                   key=schema.INSTRUCTIONS_GROUP)
            for key in LABEL_FIELDS:
                if key not in ig:
                    raise DatasetError(f"labels lack '{key}'; label the file again with `guides-pl label --data {path}`",
                                       file=path, demo=name, key=f"{schema.INSTRUCTIONS_GROUP}/{key}")


def demo_samples(path: str | os.PathLike[str], demos: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Every parsed labeled step of `demos` (default all), text only: the `InstructionDataset`
    samples the Instructor trains on (`condition`, `next_action`, `task`, `file`, `demo`, `t`, ...).
    A demo without labels, or with a label field missing, raises DatasetError naming file and field."""
    from guides_pl.instructor.dataset import InstructionDataset
    from guides_pl.instructor.demo_io import demo_names

    if demos is None:
        with open_readonly(path) as f:
            demos = demo_names(f)
    _check_labels(path, demos)
    return InstructionDataset(path, demos, image_key=None).samples


def demo_pairs(samples: Iterable[dict[str, Any]], task: str | None = None) -> list[DemoPair]:
    """The distinct (task, condition, action) of `samples` (`ExamplePool`'s key), first occurrence
    first; `task` replaces every sample's own task text."""
    seen: dict[tuple[str, str, str], DemoPair] = {}
    for s in samples:
        t = str(s["task"]) if task is None else task
        key = (t, str(s["condition"]), str(s["next_action"]))
        if key not in seen:
            seen[key] = DemoPair(t, key[1], key[2], str(s["file"]), str(s["demo"]), int(s["t"]))
    return list(seen.values())


def _sha256(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _demo_index(name: str) -> int | None:
    suffix = name[len(schema.DEMO_PREFIX):] if name.startswith(schema.DEMO_PREFIX) else ""
    return int(suffix) if suffix.isdigit() else None


def seed_pairs(log: ExecutionLog, pairs: Sequence[DemoPair], sha256: dict[str, str] | None = None,
               embeddings: np.ndarray | None = None) -> AddReport:
    """Store `pairs` (one `add_many` per task and demo, joined into the caller's transaction if
    one is open) with source "demo" and their provenance; `sha256`: file -> content digest
    (default: hashed here); `embeddings`: `(N, D)` of the pairs' text (default: embedded here)."""
    sha256 = dict(sha256 or {})
    for file in {p.file for p in pairs} - set(sha256):
        sha256[file] = _sha256(file)
    vecs = log.embed([pair_text(p.condition, p.action) for p in pairs]) if embeddings is None else embeddings
    groups: dict[tuple[str, str, str], list[int]] = {}
    for i, p in enumerate(pairs):
        groups.setdefault((p.task, p.file, p.demo), []).append(i)
    report = AddReport()
    with log.transaction():
        for (task, file, demo), idx in groups.items():
            rep = log.add_many(task, [(pairs[i].condition, pairs[i].action) for i in idx], sources=[SOURCE] * len(idx),
                               run_id=f"seed:{Path(file).name}:sha256={sha256[file]}:{demo}", episode=_demo_index(demo),
                               steps=[pairs[i].step for i in idx], embeddings=vecs[idx])
            report.added += rep.added
            report.merged += rep.merged
            report.ids += rep.ids
    return report


@dataclass
class SeedPlan:
    """What one seeding call would store, read and checked before the store is opened.

    Attributes:
        files: per input file, `{"file", "sha256", "task", "demos", "mark", "pairs"}` (its
            distinct pairs not already given by an earlier file of the call).
        steps: labeled (parsed) steps read over all files.
    """

    files: list[dict[str, Any]] = field(default_factory=list)
    steps: int = 0
    filter_key: str | None = None
    max_demos: int | None = None

    @property
    def pairs(self) -> list[DemoPair]:
        return [p for f in self.files for p in f["pairs"]]


def plan_seed(paths: Sequence[str | os.PathLike[str]], filter_key: str | None = None, max_demos: int | None = None,
              task: str | None = None) -> SeedPlan:
    """Read and check the labeled files (DatasetError naming file and field on a missing file,
    an unknown filter key, missing labels); `task` None: each file's :func:`rollout_task`."""
    if not paths:
        raise ValueError("seed: no labeled HDF5 file given")
    if max_demos is not None and (isinstance(max_demos, bool) or int(max_demos) != max_demos or max_demos < 1):
        raise ValueError(f"seed: max_demos must be a whole number >= 1 or None, got {max_demos!r}")
    plan = SeedPlan(filter_key=filter_key, max_demos=max_demos)
    seen: set[tuple[str, str, str]] = set()
    for path in paths:
        path = str(Path(path))  # as InstructionDataset writes it into its samples' "file"
        with open_readonly(path) as f:
            meta = read_file_meta(f, path)
        demos = _select(meta, filter_key, max_demos)
        if not demos:
            raise DatasetError(f"filter key '{filter_key}' lists no demos", file=path, key=f"{schema.MASK_GROUP}/{filter_key}")
        file_task = meta.task_description if task is None else task
        samples = demo_samples(path, demos)
        if not samples:
            raise DatasetError(f"no parsed labeled step in {len(demos)} demos; label the file with `guides-pl label`",
                               file=path)
        plan.steps += len(samples)
        pairs = []
        for p in demo_pairs(samples, file_task):
            if (p.task, p.condition, p.action) not in seen:
                seen.add((p.task, p.condition, p.action))
                pairs.append(p)
        sha = _sha256(path)
        selection = hashlib.sha256(json.dumps([file_task, demos]).encode()).hexdigest()[:16]
        plan.files.append({"file": path, "sha256": sha, "task": file_task, "demos": demos, "pairs": pairs,
                           "mark": f"{MARK_PREFIX}{sha}:{selection}"})
    return plan


@dataclass
class SeedReport:
    """Outcome of :func:`seed_log`; `line()` is the CLI's summary."""

    store: str
    tasks: list[str]
    files: int
    demos: int
    steps: int
    pairs: int  # distinct pairs read
    added: int = 0
    duplicates: int = 0  # pairs folded into existing records, or of files already seeded
    already_seeded: list[str] = field(default_factory=list)
    records: int = 0  # in the store afterwards

    def line(self) -> str:
        tasks = ", ".join(repr(t) for t in self.tasks)
        done = f"; already seeded: {', '.join(Path(f).name for f in self.already_seeded)}" if self.already_seeded else ""
        return (f"seeded {self.store}: {self.added} records added, {self.duplicates} duplicates "
                f"({self.pairs} distinct pairs of {self.steps} labeled steps in {self.demos} demos of {self.files} "
                f"file{'s' if self.files != 1 else ''}{done}); task {tasks}; store has {self.records}")


def seed_log(log: ExecutionLog, plan: SeedPlan) -> SeedReport:
    """Add the plan's pairs to `log` in one transaction, skipping files already seeded the same way."""
    def marked() -> set[str]:
        meta = read_meta(log.conn)
        return {f["mark"] for f in plan.files if f["mark"] in meta}

    report = SeedReport(str(log.path), sorted({f["task"] for f in plan.files}), len(plan.files),
                        sum(len(f["demos"]) for f in plan.files), plan.steps, len(plan.pairs))
    skip = marked()
    todo = [f for f in plan.files if f["mark"] not in skip]
    pairs = [p for f in todo for p in f["pairs"]]
    owner = [f["mark"] for f in todo for _ in f["pairs"]]
    vecs = log.embed([pair_text(p.condition, p.action) for p in pairs]) if pairs else None  # outside the lock
    with log.transaction() as conn:
        skip = marked()  # another process may have seeded meanwhile
        todo = [f for f in todo if f["mark"] not in skip]
        keep = [i for i, mark in enumerate(owner) if mark not in skip]
        if keep:
            rep = seed_pairs(log, [pairs[i] for i in keep], {f["file"]: f["sha256"] for f in todo},
                             embeddings=vecs[keep])
            report.added, report.duplicates = rep.added, rep.merged
        now = time.time()
        for f in todo:
            value = {"file": Path(f["file"]).name, "sha256": f["sha256"], "task": f["task"], "demos": len(f["demos"]),
                     "filter_key": plan.filter_key, "max_demos": plan.max_demos, "pairs": len(f["pairs"]),
                     "seeded_at": now}
            conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (f["mark"], json.dumps(value)))
    report.already_seeded = [f["file"] for f in plan.files if f["mark"] in skip]
    report.duplicates += sum(len(f["pairs"]) for f in plan.files if f["mark"] in skip)
    report.records = len(log)
    return report
