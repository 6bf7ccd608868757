"""Execution-log maintenance: JSONL export/import and pruning.

JSONL, one record a line: `task, condition, action, source, run_id, episode, step, created_at,
last_seen, count`, and (unless left out) `embedding` (list of D floats) with `embedding_model`.
Import re-embeds records whose embedding is missing or from another embedder, and goes through
the same deduplication as live writes, so importing a file twice adds nothing.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from guides_pl.atomic import atomic_output
from guides_pl.reflector.embed import pair_text
from guides_pl.reflector.memory.schema import SOURCES, AddReport, Record

__all__ = ["export_jsonl", "import_jsonl", "prune"]

_REQUIRED = ("task", "condition", "action")


class ExecutionLog(Protocol):
    """What these functions use of :class:`~guides_pl.reflector.memory.store.ExecutionLog` (which
    calls them): a protocol, so this module need not import the store above it."""

    embedder_name: str

    def stats(self) -> dict[str, Any]: ...
    def records(self, task: str | None = None) -> Iterator[Record]: ...
    def embeddings(self, ids: Sequence[int]) -> np.ndarray: ...
    def embed(self, texts: Sequence[str]) -> np.ndarray: ...
    def transaction(self) -> AbstractContextManager[sqlite3.Connection]: ...
    def add_many(self, task: str, pairs: Sequence[tuple[str, str]], *, sources: Sequence[str] | None = None,
                 run_id: str | None = None, episode: int | None = None, steps: Sequence[int | None] | None = None,
                 embeddings: np.ndarray | None = None, created_at: float | None = None) -> AddReport: ...


def export_jsonl(log: ExecutionLog, path: str | os.PathLike[str], task: str | None = None, embeddings: bool = True) -> int:
    """Write the log (or one task) to `path` (temp file + rename); returns the record count."""
    n = 0
    model = log.stats()["embedding_model"]  # the vectors' own embedder, whatever this handle was opened with
    with atomic_output(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            batch: list = []

            def flush() -> None:
                vecs = log.embeddings([r.id for r in batch]) if embeddings and batch else None
                for j, rec in enumerate(batch):
                    row = {"task": rec.task, "condition": rec.condition, "action": rec.action, "source": rec.source,
                           "run_id": rec.run_id, "episode": rec.episode, "step": rec.step,
                           "created_at": rec.created_at, "last_seen": rec.last_seen, "count": rec.count}
                    if vecs is not None:
                        row["embedding_model"] = model
                        row["embedding"] = [round(float(x), 7) for x in vecs[j]]
                    f.write(json.dumps(row, ensure_ascii=False) + "\n")
                batch.clear()

            for rec in log.records(task):
                batch.append(rec)
                n += 1
                if len(batch) >= 1000:
                    flush()
            flush()
            f.flush()
            os.fsync(f.fileno())
    return n


def import_jsonl(log: ExecutionLog, path: str | os.PathLike[str]) -> AddReport:
    """Add the records of a JSONL file (validated line by line, errors name file and line)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such JSONL file")
    rows: list[dict] = []
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as err:
                raise ValueError(f"{path}:{lineno}: not valid JSON ({err.msg})") from None
            if not isinstance(row, dict):
                raise ValueError(f"{path}:{lineno}: expected a JSON object, got {type(row).__name__}")
            for key in _REQUIRED:
                if not isinstance(row.get(key), str) or not row[key].strip():
                    raise ValueError(f"{path}:{lineno}: field {key!r} must be a non-empty string")
            if row.get("source", "instructor") not in SOURCES:
                raise ValueError(f"{path}:{lineno}: field 'source' must be one of {SOURCES}, got {row['source']!r}")
            emb = row.get("embedding")
            if emb is not None and (not isinstance(emb, list) or not all(isinstance(x, (int, float)) for x in emb)):
                raise ValueError(f"{path}:{lineno}: field 'embedding' must be a list of numbers")
            rows.append(row)
    total = AddReport()
    for start in range(0, len(rows), 1000):  # one transaction per 1000 lines
        chunk = rows[start:start + 1000]
        need = [i for i, r in enumerate(chunk) if not _reusable(log, r)]
        fresh = log.embed([_text(chunk[i]) for i in need]) if need else None
        needed = set(need)
        embs = [None if i in needed else np.asarray(r["embedding"], np.float32) for i, r in enumerate(chunk)]
        for j, i in enumerate(need):
            embs[i] = fresh[j]
        with log.transaction():
            for r, e in zip(chunk, embs, strict=True):
                _merge(total, log.add_many(
                    r["task"], [(r["condition"], r["action"])], sources=[r.get("source", "instructor")],
                    run_id=r.get("run_id"), episode=r.get("episode"), steps=[r.get("step")],
                    created_at=r.get("created_at"), embeddings=e[None]))
    return total


def _text(row: dict) -> str:
    return pair_text(row["condition"], row["action"])


def _reusable(log: ExecutionLog, row: dict) -> bool:
    return row.get("embedding") is not None and row.get("embedding_model") == log.embedder_name


def _merge(total: AddReport, rep: AddReport) -> None:
    total.added += rep.added
    total.merged += rep.merged
    total.ids.extend(rep.ids)


def prune(log: ExecutionLog, max_records: int | None = None, older_than_s: float | None = None,
          task: str | None = None, source: str | None = None, dry_run: bool = False) -> int:
    """Delete records; returns how many were (or, with `dry_run`, would be) deleted.

    Filters combine: `older_than_s` drops records not seen for that long; `task`/`source`
    restrict the candidates; `max_records` then keeps only the most recently seen ones.
    With no age or size limit, every record matching `task`/`source` is deleted.
    """
    where, args = ["1=1"], []
    if task is not None:
        where.append("task_id = (SELECT id FROM tasks WHERE name = ?)")
        args.append(task)
    if source is not None:
        where.append("source = ?")
        args.append(source)
    cond = " AND ".join(where)
    clauses = []
    if older_than_s is not None:
        clauses.append((f"SELECT id FROM records WHERE {cond} AND last_seen < ?", [*args, time.time() - older_than_s]))
    if max_records is not None:
        clauses.append((f"SELECT id FROM records WHERE {cond} ORDER BY last_seen DESC, id DESC LIMIT -1 OFFSET ?",
                        [*args, int(max_records)]))
    if not clauses:
        clauses.append((f"SELECT id FROM records WHERE {cond}", args))
    sel = " UNION ".join(q for q, _ in clauses)
    sel_args = [a for _, qa in clauses for a in qa]
    with log.transaction() as conn:
        n = int(conn.execute(f"SELECT COUNT(*) FROM ({sel})", sel_args).fetchone()[0])
        if n and not dry_run:
            conn.execute(f"DELETE FROM records WHERE id IN ({sel})", sel_args)
            # Saved and in-memory indexes of every process are now stale: they rebuild.
            conn.execute("UPDATE meta SET value = CAST(CAST(value AS INTEGER) + 1 AS TEXT) WHERE key = 'generation'")
    return n
