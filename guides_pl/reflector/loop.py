"""The Reflector's refinement loop (paper, "Reflector: Inference-Time Action Refinement").

At each step the Instructor answers; when `Conf(a) < tau` the Reflector

1. asks the diagnosis LLM, given the Instructor's thinking steps and the task, for the key
   information still needed (one sentence: the query),
2. retrieves the top-k (condition, action) pairs nearest that query from the execution log,
3. re-prompts the Instructor with the original inputs plus the examples (after the seed's
   "Here are some examples to help you decide..." sentence) and lets the new answer replace the
   old one, repeating up to `max_iterations` times while the confidence stays below `tau`.

The final pair of each step is buffered per batch slot; :meth:`Reflector.end_episode` writes a
successful episode's pairs to the log (source "reflector" for refined steps), which is how the
log grows run after run. :class:`ReflectorStats` records trigger rate, confidence before/after
and the extra time per step.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from guides_pl.instructor.prompt import format_examples_text
from guides_pl.mapping_file import read_mapping
from guides_pl.reflector.confidence import ConfidenceTrigger
from guides_pl.reflector.llm import FallbackLLM, LLMBackend, TemplateLLM, make_llm
from guides_pl.reflector.memory import AddReport, ExecutionLog, Record

log = logging.getLogger(__name__)

__all__ = ["Reflector", "ReflectorConfig", "ReflectorStats", "format_examples"]


def format_examples(records: Sequence[Record]) -> str:
    """The augmented context, one line per example, in the paper's wording (the prompt builder's)."""
    return format_examples_text([(r.condition, r.action) for r in records])


@dataclass
class ReflectorStats:
    """Counters of one Reflector; `summary()` is what rollouts record."""

    steps: int = 0
    triggered: int = 0
    reprompted: int = 0
    no_examples: int = 0
    changed: int = 0  # triggered answers whose Next Action the reflection changed
    conf_before: list[float] = field(default_factory=list)
    conf_after: list[float] = field(default_factory=list)
    extra_time_s: float = 0.0

    def summary(self) -> dict[str, float | int | None]:
        def mean(xs: list[float]) -> float | None:
            xs = [x for x in xs if not math.isnan(x)]
            return sum(xs) / len(xs) if xs else None

        return {
            "steps": self.steps, "triggered": self.triggered, "reprompted": self.reprompted,
            "no_examples": self.no_examples, "changed": self.changed, "trigger_rate": self.triggered / self.steps if self.steps else None,
            "conf_before": mean(self.conf_before), "conf_after": mean(self.conf_after),
            "extra_time_per_step_s": self.extra_time_s / self.steps if self.steps else None,
            "extra_time_s": self.extra_time_s,
        }

    def merge(self, other: ReflectorStats) -> ReflectorStats:
        """Sum of two stats (e.g. from rollout workers)."""
        return ReflectorStats(
            self.steps + other.steps, self.triggered + other.triggered, self.reprompted + other.reprompted,
            self.no_examples + other.no_examples, self.changed + other.changed, self.conf_before + other.conf_before,
            self.conf_after + other.conf_after, self.extra_time_s + other.extra_time_s,
        )


def _conf(out: Any) -> float:
    return float("nan") if out.confidence is None else float(out.confidence)


class Reflector:
    """Confidence-triggered refinement of Instructor answers with retrieval from an execution log.

    Args:
        instructor: has `generate(images, states, tasks, extra_context=None) -> list[InstructorOutput]`.
        memory: an :class:`ExecutionLog`, a path to one, or None (reflection then has nothing to
            retrieve and never re-prompts; it is still counted).
        llm: the diagnosis backend; default :class:`TemplateLLM`. Other backends are wrapped in
            :class:`FallbackLLM` so an unreachable endpoint degrades to the template, loudly.
        tau: trigger threshold on `Conf(a)`.
        k: examples retrieved per reflection.
        max_iterations: re-prompts per step while the confidence stays below `tau`.
        same_task_only: retrieve only pairs of the current task (the paper's M_task).
        run_id: provenance written with stored pairs.
        max_records: cap of the log: after each write the least recently seen records beyond it
            are pruned (None: no cap).
        trace: a JSONL file; each reflection appends one line with what every step produced
            (the thinking given to the LLM, its diagnosis and which backend wrote it, the query,
            the examples, the answers and confidences before and after). None: only `events`.
    """

    def __init__(self, instructor: Any, memory: ExecutionLog | str | os.PathLike[str] | None = None,
                 llm: LLMBackend | None = None, tau: float = 0.7, k: int = 3, max_iterations: int = 1,
                 same_task_only: bool = True, min_score: float | None = None, run_id: str | None = None,
                 max_records: int | None = None, trace: str | os.PathLike[str] | None = None) -> None:
        self.instructor = instructor
        self.memory = ExecutionLog(memory) if isinstance(memory, (str, os.PathLike)) else memory
        llm = llm or TemplateLLM()
        self.llm = llm if isinstance(llm, (TemplateLLM, FallbackLLM)) else FallbackLLM(llm)
        self.trigger = ConfidenceTrigger(tau)
        self.k, self.max_iterations = int(k), int(max_iterations)
        self.same_task_only, self.min_score = same_task_only, min_score
        self.run_id = run_id or time.strftime("run-%Y%m%d-%H%M%S")
        self.stats = ReflectorStats()
        self.events: deque[dict[str, Any]] = deque(maxlen=1000)  # last reflections (the trace lines)
        if max_records is not None and int(max_records) < 1:
            raise ValueError(f"Reflector: max_records must be >= 1 or None, got {max_records!r}")
        self.max_records = None if max_records is None else int(max_records)
        self.trace = None if trace is None else os.fspath(trace)
        self._episodes: dict[int, list[tuple[str, str, str, int]]] = {}  # slot -> (cond, action, source, step)
        self._steps: dict[int, int] = {}
        self._tasks: dict[int, str] = {}
        self._episode_counter = 0
        #: per entry of the last `generate` batch: the Instructor's own next_action when the
        #: reflection changed it, else None (an experiment checks changed answers against the oracle)
        self.last_revisions: list[str | None] = []
        log.info("Reflector: tau=%.2f k=%d diagnosis by %s", self.trigger.tau, self.k, self.llm.name)

    # ---- one step ----------------------------------------------------------------------------------
    def generate(self, images: Any, states: Any, tasks: Sequence[str]) -> list[Any]:
        """Instructor answers for a batch, refined where confidence is low; buffered for the log."""
        images, states, tasks = list(images), list(states), list(tasks)
        outputs = list(self.instructor.generate(images, states, tasks))
        outputs, sources = self.reflect(images, states, tasks, outputs)
        for slot, (out, src) in enumerate(zip(outputs, sources, strict=True)):
            self._tasks[slot] = tasks[slot]
            step = self._steps.get(slot, 0)
            self._steps[slot] = step + 1
            if out.parsed and out.condition.strip() and out.next_action.strip():
                self._episodes.setdefault(slot, []).append((out.condition, out.next_action, src, step))
        return outputs

    def reflect(self, images: Sequence[Any], states: Sequence[Any], tasks: Sequence[str],
                outputs: Sequence[Any]) -> tuple[list[Any], list[str]]:
        """Refine the low-confidence entries of `outputs`; returns (outputs, source per entry) and
        sets `last_revisions`.

        Re-prompts of one iteration go to the Instructor as one batch (per-query extra_context).
        """
        outputs, sources = list(outputs), ["instructor"] * len(outputs)
        self.last_revisions = [None] * len(outputs)
        self.stats.steps += len(outputs)
        pending = [i for i, out in enumerate(outputs) if self.trigger(out.confidence)]
        if not pending:
            return outputs, sources
        t0 = time.perf_counter()
        before = {i: _conf(outputs[i]) for i in pending}
        first = {i: outputs[i].next_action.strip() for i in pending}
        self.stats.triggered += len(pending)
        shown: dict[int, set[int]] = {i: set() for i in pending}  # later iterations get fresh examples
        for _ in range(self.max_iterations):
            found = {i: self._examples_for(outputs[i], tasks[i], shown[i]) for i in pending}
            contexts = {i: ctx for i, (ctx, _) in found.items()}
            ask = [i for i in pending if contexts[i]]
            self.stats.no_examples += len(pending) - len(ask)
            if not ask:
                break
            self.stats.reprompted += len(ask)
            new = self.instructor.generate([images[i] for i in ask], [states[i] for i in ask], [tasks[i] for i in ask],
                                           extra_context=[contexts[i] for i in ask])
            for i, out in zip(ask, new, strict=True):
                event = found[i][1]
                event.update(conf_after=out.confidence, answer_after=[out.condition, out.next_action],
                             parsed_after=bool(out.parsed))
                if out.parsed or not outputs[i].parsed:  # an unparseable re-answer never replaces a parsed one
                    outputs[i], sources[i] = out, "reflector"
                event["replaced"] = sources[i] == "reflector" and outputs[i] is out
                self._write_trace(event)
            pending = [i for i in ask if self.trigger(outputs[i].confidence)]
            if not pending:
                break
        for i in before:
            if outputs[i].next_action.strip() != first[i]:
                self.stats.changed += 1
                self.last_revisions[i] = first[i]
            self.stats.conf_before.append(before[i])
            self.stats.conf_after.append(_conf(outputs[i]))
        self.stats.extra_time_s += time.perf_counter() - t0
        return outputs, sources

    def _examples_for(self, out: Any, task: str, shown: set[int]) -> tuple[str, dict[str, Any]]:
        """Steps 1-2 for one answer: diagnostic query, top-k retrieval, formatted examples ('' if none)."""
        thinking = (out.chain_of_thought or out.raw or "").strip() or f"Condition: {out.condition}"
        fallbacks = getattr(self.llm, "fallbacks", 0)
        diagnosis = self.llm.diagnose(thinking, task)
        backend = self.llm
        if isinstance(backend, FallbackLLM):
            backend = backend.fallback if backend.fallbacks > fallbacks else backend.primary
        query = diagnosis
        if not query.strip():  # a bare local model may say nothing usable
            log.warning("Reflector: %s returned no query; using the template", self.llm.name)
            backend = TemplateLLM()
            query = backend.diagnose(thinking, task)
        examples = [] if self.memory is None else [r for r in self.memory.search(
            query, k=self.k + len(shown), task=task if self.same_task_only else None, min_score=self.min_score)
            if r.id not in shown][: self.k]
        shown.update(r.id for r in examples)
        # the template is no language model: every record says so, beside the sentence it wrote
        event = {"run_id": self.run_id, "task": task, "thinking": thinking, "diagnosis": diagnosis,
                 "diagnosis_by": backend.name, "diagnosis_is_template": isinstance(backend, TemplateLLM),
                 "query": query, "answer_before": [out.condition, out.next_action], "conf_before": out.confidence,
                 "examples": [(r.condition, r.action, r.score, r.run_id) for r in examples]}
        self.events.append(event)
        if not examples:
            self._write_trace(event)  # no re-prompt: the record ends at the retrieval
        return format_examples(examples), event

    def _write_trace(self, event: dict[str, Any]) -> None:
        """Append one JSON line to `trace` (one write call per line: workers may share the file)."""
        if self.trace is None:
            return
        import json

        line = (json.dumps(event, default=float) + "\n").encode()
        fd = os.open(self.trace, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            os.write(fd, line)
        finally:
            os.close(fd)

    # ---- episodes ----------------------------------------------------------------------------------
    def end_episode(self, success: bool | Sequence[bool], episode: int | None = None) -> AddReport:
        """Close the episode of every batch slot; store the pairs of the successful ones.

        Args:
            success: one bool for all slots, or one per slot.
            episode: provenance episode index (default: a counter of this Reflector).
        """
        report = AddReport()
        slots = sorted(self._steps)
        per_slot = hasattr(success, "__len__")  # a list/array of flags, else one flag (bool, np.bool_)
        flags = [bool(success[s]) for s in slots] if per_slot else [bool(success)] * len(slots)
        for slot, ok in zip(slots, flags, strict=True):
            ep = (episode if episode is not None else self._episode_counter) + slot
            buf = self._episodes.get(slot, [])
            if ok and self.memory is not None and buf:
                rep = self.memory.add_many(self._tasks[slot], [(c, a) for c, a, _, _ in buf],
                                           sources=[s for _, _, s, _ in buf], steps=[t for *_, t in buf],
                                           run_id=self.run_id, episode=ep)
                report.added += rep.added
                report.merged += rep.merged
                report.ids += rep.ids
        if self.memory is not None and self.max_records is not None and report.added:
            report.pruned = self.memory.prune(max_records=self.max_records)
        self._episode_counter += max(len(slots), 1)
        self.reset()
        return report

    def reset(self) -> None:
        """Drop the buffered pairs of the current episode (e.g. after an aborted rollout)."""
        self._episodes.clear()
        self._tasks.clear()
        self._steps.clear()


@dataclass
class ReflectorConfig:
    """Picklable Reflector options (for rollout workers and CLIs); `build(instructor)` makes one.

    `llm` is `template`, `local` (needs `llm_model`) or `openai` (needs `llm_base_url` and
    `llm_model`; the key, if any, is read from the environment variable `llm_api_key_env`).
    `embedder` is `minilm` (the packaged sentence encoder) or `hashing` (lexical, no model).
    `tau` is a number, or `{quantile: r, data: [labeled .hdf5, ...]}`: calibrated at `build` on
    the Instructor's answers to those files' held-out frames so the Reflector fires on a share r
    (`guides_pl.reflector.calibrate.resolve_tau`; each rollout worker calibrates once).
    `seed_data` (labeled .hdf5 files; with `seed_filter_key` / `seed_max_demos` choosing their
    demos) seeds the log with the demos' labels before the first episode, under each file's task
    description (`guides_pl.reflector.memory.seed`, as `guides-pl memory seed`): once per store,
    idempotent, so every worker's `build` may call it. `seed_dedup_threshold` is the cosine at
    which a seeded pair folds into a stored one (the store's 0.95; null: exact text only).
    """

    store: str
    tau: float | dict[str, Any] = 0.7
    k: int = 3
    max_iterations: int = 1
    same_task_only: bool = True
    llm: str = "template"
    llm_model: str | None = None
    llm_base_url: str | None = None
    llm_api_key_env: str | None = None
    llm_timeout_s: float = 10.0
    embedder: str = "minilm"
    run_id: str | None = None
    max_records: int | None = None
    trace: str | None = None
    seed_data: list[str] | None = None
    seed_filter_key: str | None = None
    seed_max_demos: int | None = None
    seed_dedup_threshold: float | None = 0.95

    @classmethod
    def load(cls, spec: str | os.PathLike[str] | dict[str, Any]) -> ReflectorConfig:
        """From a dict, a YAML/JSON file (flat, or LightningCLI `class_path`/`init_args`), or a
        store path (`*.sqlite`/`*.db`: defaults for everything else). Errors name file and field."""
        import dataclasses

        source = "<dict>"
        if isinstance(spec, (str, os.PathLike)):
            path = os.fspath(spec)
            if not path.endswith((".yaml", ".yml", ".json")):
                return cls(store=path)
            source = path
            spec = read_mapping(path, what="Reflector fields", where=f"{path} (Reflector config)")
        if not isinstance(spec, dict):
            raise ValueError(f"{source}: a Reflector config must be a mapping, got {type(spec).__name__}")
        if "init_args" in spec:
            spec = spec["init_args"] or {}
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(spec) - fields)
        if unknown:
            raise ValueError(f"{source}: unknown Reflector field(s) {unknown}; expected some of {sorted(fields)}")
        if "store" not in spec:
            raise ValueError(f"{source}: field 'store' (the execution log path) is required")
        return cls(**spec)

    def build(self, instructor: Any) -> Reflector:
        self._check_embedder()  # before a calibration or the seed files are read
        tau = self.tau
        if isinstance(tau, dict):
            from guides_pl.reflector.calibrate import resolve_tau

            tau, row = resolve_tau(tau, instructor, source=f"Reflector config (store {self.store})")
            log.info("Reflector: tau %.4f calibrated for trigger rate %.2f (%.2f on %d frames)", tau,
                     row["target_rate"], row["rate"], row["frames"])
        plan = self.seed_plan()  # seed files are read and checked before the store is opened
        memory = self.open_log()
        if plan is not None:
            self.seed(memory, plan)
        llm = make_llm(self.llm, model=self.llm_model, base_url=self.llm_base_url, api_key_env=self.llm_api_key_env,
                       timeout_s=self.llm_timeout_s)
        return Reflector(instructor, memory, llm=llm, tau=tau, k=self.k, max_iterations=self.max_iterations,
                         same_task_only=self.same_task_only, run_id=self.run_id, max_records=self.max_records,
                         trace=self.trace)

    def open_log(self) -> ExecutionLog:
        """The execution log at `store`, with this config's embedder."""
        from guides_pl.reflector.embed import HashingEmbedder, SentenceEncoder

        self._check_embedder()
        return ExecutionLog(self.store, embedder=SentenceEncoder() if self.embedder == "minilm" else HashingEmbedder())

    def _check_embedder(self) -> None:
        if self.embedder not in ("minilm", "hashing"):
            raise ValueError(f"ReflectorConfig.embedder must be 'minilm' or 'hashing', got {self.embedder!r}")

    def seed_store(self) -> Any:
        """Seed the log at `store` from `seed_data` now (idempotent; a no-op without it), so that a
        caller can measure the log's size after seeding and before the first episode; the
        `SeedReport` or None."""
        plan = self.seed_plan()
        if plan is None:
            return None
        memory = self.open_log()
        try:
            return self.seed(memory, plan)
        finally:
            memory.close()

    def seed_plan(self) -> Any:
        """The `SeedPlan` of `seed_data` (None without it); errors name the file and field."""
        if not self.seed_data:
            return None
        from guides_pl.reflector.memory.seed import plan_seed

        paths = [self.seed_data] if isinstance(self.seed_data, (str, os.PathLike)) else list(self.seed_data)
        return plan_seed(paths, filter_key=self.seed_filter_key, max_demos=self.seed_max_demos)

    def seed(self, memory: ExecutionLog, plan: Any = None) -> Any:
        """Seed `memory` from `seed_data` (a no-op without it, and for files already seeded); the
        `SeedReport`, or None without `seed_data`."""
        plan = plan if plan is not None else self.seed_plan()
        if plan is None:
            return None
        from guides_pl.reflector.memory.seed import seed_log

        kept, memory.dedup_threshold = memory.dedup_threshold, self.seed_dedup_threshold
        try:
            report = seed_log(memory, plan)
        finally:
            memory.dedup_threshold = kept  # episodes' pairs fold at the store's own threshold
        log.info("Reflector: %s", report.line())
        return report
