"""The execution log M_task: the Reflector's lifelong memory of successful (condition, action) pairs.

One SQLite file (stdlib `sqlite3`, WAL journal, busy timeout) shared by any number of processes:
every write is one `BEGIN IMMEDIATE` transaction, so a crash loses at most the transaction in
flight and concurrent writers never lose each other's records. Each record holds its task, the
pair, its embedding (float32 blob) and provenance (run id, episode, step, time, source).

Near-identical pairs are stored once (their `count` grows): first an exact hash of the normalised
text within the task, then cosine >= `dedup_threshold` against the task's stored pairs
(:mod:`~guides_pl.reflector.memory.dedup`). Retrieval
is top-k cosine through :class:`~guides_pl.reflector.index.GroupedIndex` (exact while small, faiss
IVF when large), kept in sync incrementally from the store and saved beside it
(`<store>.index.npz`) so a large log is not re-indexed at every start.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import threading
import time
import urllib.parse
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.reflector.embed import SentenceEncoder, embedder_name, pair_text
from guides_pl.reflector.index import GroupedIndex, normalize
from guides_pl.reflector.memory.dedup import plan_merges, text_hash
from guides_pl.reflector.memory.index import IndexSyncMixin
from guides_pl.reflector.memory.io import export_jsonl as _export_jsonl
from guides_pl.reflector.memory.io import import_jsonl as _import_jsonl
from guides_pl.reflector.memory.io import prune as _prune
from guides_pl.reflector.memory.schema import (
    SOURCES,
    AddReport,
    ExecutionLogError,
    Record,
    begin_immediate,
    create_schema,
    read_meta,
    validate_store,
)

__all__ = ["AddReport", "ExecutionLog", "ExecutionLogError", "Record", "SOURCES", "log_size", "text_hash"]

_COLS = "r.id, t.name, r.condition, r.action, r.source, r.run_id, r.episode, r.step, r.created_at, r.last_seen, r.count"


class ExecutionLog(IndexSyncMixin):
    """A persistent, process-safe store of (condition, action) pairs with top-k retrieval.

    Args:
        path: the SQLite file; created (with its folder) when missing. An existing file that is
            not a valid execution log raises :class:`ExecutionLogError` and is left untouched.
        embedder: `texts -> (N, D)`; default the packaged all-MiniLM-L6-v2, loaded on first use.
        dedup_threshold: cosine at or above which a pair of the same task is a duplicate
            (None: exact-text dedup only).
        ann_threshold: per-task size at which search switches from numpy to faiss IVF.
        nprobe: IVF lists (of ~sqrt(N)) scanned per query. 8 keeps recall@5 at 1.0 on the
            clustered 1M benchmark (benchmarks/memory_topk.py) at ~half the CPU of 16; raise it
            (or call :meth:`set_nprobe`) for embeddings with less cluster structure.
        busy_timeout_s: how long a writer waits for another's transaction.
        read_only: open without creating or writing anything (CLI `stats`/`export`).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        embedder: Callable[[Sequence[str]], np.ndarray] | None = None,
        dedup_threshold: float | None = 0.95,
        ann_threshold: int = 50_000,
        nprobe: int = 8,
        busy_timeout_s: float = 60.0,
        read_only: bool = False,
        synchronous: str = "NORMAL",
    ) -> None:
        self.path = Path(path)
        self.embedder = embedder if embedder is not None else SentenceEncoder()
        self.embedder_name = embedder_name(self.embedder)
        self.dedup_threshold = dedup_threshold
        self.ann_threshold, self.nprobe = int(ann_threshold), int(nprobe)
        self.busy_timeout_s = float(busy_timeout_s)
        self.read_only = read_only
        self.synchronous = synchronous
        self.index_path = self.path.with_name(self.path.name + ".index.npz")
        self._lock = threading.RLock()
        self._index: GroupedIndex | None = None
        self._synced_id, self._synced_gen, self._saved_id = 0, -1, 0
        self._synced_version: int | None = None  # PRAGMA data_version at the last sync (None: re-sync)
        self._tasks: dict[str, int] = {}
        self._conn = self._open()

    # ---- connection -------------------------------------------------------------------------------
    def _open(self) -> sqlite3.Connection:
        self._pid = os.getpid()
        existed = self.path.exists() and self.path.stat().st_size > 0
        if self.read_only and not existed:
            raise ExecutionLogError(f"{self.path}: no execution log at this path")
        if not existed:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        # The path is percent-quoted: unquoted, SQLite would read '#' as the end of the path, '?'
        # as the start of options and '%XX' as an escape, and open (or create) another file.
        uri = f"file:{urllib.parse.quote(str(self.path.resolve()))}?mode={'ro' if self.read_only else 'rwc'}"
        conn = sqlite3.connect(uri, uri=True, timeout=self.busy_timeout_s, isolation_level=None, check_same_thread=False)
        with self._errors(conn):
            conn.execute(f"PRAGMA busy_timeout={int(self.busy_timeout_s * 1000)}")
            if existed:
                validate_store(conn, self.path, self.read_only)
            if not self.read_only:
                conn.execute("PRAGMA journal_mode=WAL")
                conn.execute(f"PRAGMA synchronous={self.synchronous}")
                if not existed or not self._meta(conn):
                    create_schema(conn)
        return conn

    _meta = staticmethod(read_meta)

    @contextlib.contextmanager
    def _errors(self, conn: sqlite3.Connection | None = None) -> Iterator[None]:
        try:
            yield
        except sqlite3.OperationalError as err:
            if "locked" in str(err) or "busy" in str(err):
                raise ExecutionLogError(f"{self.path}: store busy for more than {self.busy_timeout_s:.0f} s ({err})") from err
            raise ExecutionLogError(f"{self.path}: {err}") from err
        except sqlite3.DatabaseError as err:
            if conn is not None and conn is not getattr(self, "_conn", None):
                conn.close()
            raise ExecutionLogError(f"{self.path}: corrupt or not an SQLite file ({err}); the file was left untouched") from err

    @property
    def conn(self) -> sqlite3.Connection:
        if os.getpid() != self._pid:  # forked: SQLite connections must not cross fork()
            self._conn, self._index, self._tasks = self._open(), None, {}
        return self._conn

    def close(self) -> None:
        """Save a large (ANN) index if it grew since the last save, then close the connection."""
        with self._lock:
            if self._index is not None and not self.read_only and self._synced_id > self._saved_id:
                if any(g.is_ann for g in self._index.groups.values()):
                    self.save_index()
            self._conn.close()

    def set_nprobe(self, nprobe: int) -> None:
        """IVF lists scanned per query by large tasks' indexes (recall vs. speed), from now on."""
        with self._lock:
            self.nprobe = int(nprobe)
            if self._index is not None:
                self._index.set_nprobe(nprobe)

    def __enter__(self) -> ExecutionLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (`BEGIN IMMEDIATE` ... `COMMIT`); nested calls join the outer one."""
        with self._lock, self._errors():
            conn = self.conn
            if conn.in_transaction:
                yield conn
                return
            begin_immediate(conn, self.busy_timeout_s)
            try:
                yield conn
                conn.execute("COMMIT")
                self._synced_version = None  # our own commits leave data_version as is: re-sync once
            except BaseException:
                conn.execute("ROLLBACK")
                self._index = None  # it may hold rows of the rolled-back transaction
                raise

    # ---- writing -----------------------------------------------------------------------------------
    def _task_id(self, conn: sqlite3.Connection, task: str, create: bool) -> int | None:
        if task in self._tasks:
            return self._tasks[task]
        if create:
            conn.execute("INSERT OR IGNORE INTO tasks(name) VALUES (?)", (task,))
        row = conn.execute("SELECT id FROM tasks WHERE name = ?", (task,)).fetchone()
        if row is not None:
            self._tasks[task] = int(row[0])
        return None if row is None else int(row[0])

    def _check_embedder(self, conn: sqlite3.Connection, dim: int) -> None:
        meta = self._meta(conn)
        if "embedding_model" not in meta:
            conn.executemany("INSERT OR IGNORE INTO meta(key, value) VALUES (?, ?)",
                             [("embedding_model", self.embedder_name), ("dim", str(dim))])
        elif meta["embedding_model"] != self.embedder_name or int(meta["dim"]) != dim:
            raise ExecutionLogError(
                f"{self.path}: store holds {meta['dim']}-d embeddings of {meta['embedding_model']!r}; "
                f"refusing to mix in {dim}-d vectors of {self.embedder_name!r}"
            )

    def embed(self, texts: Sequence[str]) -> np.ndarray:
        """`(N,)` texts -> `(N, D)` normalised float32 with this log's embedder."""
        return normalize(np.asarray(self.embedder(list(texts)), np.float32).reshape(len(texts), -1))

    def add(self, task: str, condition: str, action: str, *, source: str = "instructor", run_id: str | None = None,
            episode: int | None = None, step: int | None = None, embedding: np.ndarray | None = None,
            created_at: float | None = None) -> int:
        """Store one pair (or fold it into its duplicate); returns the record id."""
        rep = self.add_many(task, [(condition, action)], sources=[source], run_id=run_id, episode=episode,
                            steps=[step], embeddings=None if embedding is None else np.asarray(embedding)[None],
                            created_at=created_at)
        return rep.ids[0]

    def add_episode(self, task: str, pairs: Sequence[Any], success: bool, provenance: dict[str, Any] | None = None) -> AddReport:
        """Store the final pair of each step of an episode, if it succeeded (the paper's M_task).

        Args:
            pairs: per step, `(condition, action)`, `(condition, action, source)` or an object
                with `.condition` and `.next_action` (an `InstructorOutput`); step = position.
            success: failed episodes are not stored (returns an empty report).
            provenance: `run_id`, `episode`, optional `source` default and `created_at`.
        """
        if not success or not pairs:
            return AddReport()
        prov = dict(provenance or {})
        conds, sources = [], []
        for p in pairs:
            if hasattr(p, "next_action"):
                conds.append((p.condition, p.next_action))
                sources.append(getattr(p, "source", prov.get("source", "instructor")))
            else:
                conds.append((p[0], p[1]))
                sources.append(p[2] if len(p) > 2 else prov.get("source", "instructor"))
        return self.add_many(task, conds, sources=sources, run_id=prov.get("run_id"), episode=prov.get("episode"),
                             steps=list(range(len(pairs))), created_at=prov.get("created_at"))

    def add_many(self, task: str, pairs: Sequence[tuple[str, str]], *, sources: Sequence[str] | None = None,
                 run_id: str | None = None, episode: int | None = None, steps: Sequence[int | None] | None = None,
                 embeddings: np.ndarray | None = None, created_at: float | None = None) -> AddReport:
        """Store many pairs of one task in one transaction (embedding them first, outside it)."""
        if self.read_only:
            raise ExecutionLogError(f"{self.path}: opened read-only")
        pairs = [(str(c), str(a)) for c, a in pairs]
        sources = list(sources) if sources is not None else ["instructor"] * len(pairs)
        steps = list(steps) if steps is not None else [None] * len(pairs)
        for s in sources:
            if s not in SOURCES:
                raise ValueError(f"source must be one of {SOURCES}, got {s!r}")
        vecs = self.embed([pair_text(c, a) for c, a in pairs]) if embeddings is None else normalize(embeddings)
        vecs = vecs.reshape(len(pairs), -1)
        now = time.time() if created_at is None else float(created_at)
        hashes = [text_hash(c, a) for c, a in pairs]
        with self.transaction() as conn:
            self._check_embedder(conn, vecs.shape[1])
            tid = self._task_id(conn, task, create=True)
            group = self._sync(conn).groups.get(tid)
            existing: dict[str, int] = {}
            for i in range(0, len(hashes), 900):  # SQLite's bound-parameter limit
                part = hashes[i : i + 900]
                existing.update(conn.execute(f"SELECT text_hash, id FROM records WHERE task_id = ? AND text_hash IN "
                                             f"({','.join('?' * len(part))})", [tid, *part]).fetchall())
            near_s, near_i = (group.search(vecs, 1) if group is not None and self.dedup_threshold is not None
                              else (np.full((len(pairs), 1), -np.inf), np.full((len(pairs), 1), -1)))
            plan = plan_merges(hashes, vecs, existing, near_s, near_i, self.dedup_threshold)
            new, target = plan.new, plan.target
            conn.executemany("UPDATE records SET count = count + ?, last_seen = ? WHERE id = ?",
                             [(c, now, rid) for rid, c in plan.old_counts.items()])
            first = int(conn.execute("SELECT COALESCE(MAX(id), 0) FROM records").fetchone()[0])
            conn.executemany(
                "INSERT INTO records(task_id, condition, action, text_hash, embedding, source, run_id, episode, step,"
                " created_at, last_seen, count) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(tid, pairs[j][0], pairs[j][1], hashes[j], vecs[j].tobytes(), sources[j], run_id, episode, steps[j],
                  now, now, plan.counts[("new", j)]) for j in new])
            # We hold the write lock, so the rows above `first` are exactly ours, in insertion order.
            ids = [int(r[0]) for r in conn.execute("SELECT id FROM records WHERE id > ? ORDER BY id", (first,))]
            row_id = dict(zip(new, ids, strict=True))
            if new:
                self._index.add(np.array(ids), vecs[new], np.full(len(new), tid))
                self._synced_id = max(self._synced_id, ids[-1])
        grown = self._index is not None and any(g.needs_retrain for g in self._index.groups.values())
        if grown and not self.conn.in_transaction:
            with self._lock, self._errors():  # outside the write lock: other writers go on meanwhile
                self._retrain_grown(self.conn)
        report = AddReport(added=len(new), merged=len(pairs) - len(new))
        report.ids = [ref if kind == "old" else row_id[ref] for kind, ref in target]
        return report

    # ---- reading -----------------------------------------------------------------------------------
    def search(self, query: str | np.ndarray, k: int = 3, task: str | None = None, min_score: float | None = None) -> list[Record]:
        """Top-k records by cosine to `query` (text, embedded with this log's embedder, or a `(D,)` vector).

        `task` restricts retrieval to that task's pairs. Scores are exact cosines (candidates from
        an approximate index are re-scored from the stored vectors).
        """
        q = self.embed([query])[0] if isinstance(query, str) else normalize(np.asarray(query).reshape(-1))
        with self._lock, self._errors():
            conn = self.conn
            tid = None
            if task is not None:
                tid = self._task_id(conn, task, create=False)
                if tid is None:
                    return []
            index = self._current_index(conn)
            approx = any(g.is_ann for t, g in index.groups.items() if tid is None or t == tid)
            # An approximate (8-bit) index over-fetches 2k; the exact cosines below pick the final k.
            _, ids = index.search(q, max(2 * k, k + 5) if approx else k, group=tid)
            if not len(ids):
                return []
            rows = conn.execute(f"SELECT {_COLS}, r.embedding FROM records r JOIN tasks t ON t.id = r.task_id "
                                f"WHERE r.id IN ({','.join('?' * len(ids))})", ids.tolist()).fetchall()
        if not rows:
            return []
        scores = np.frombuffer(b"".join(r[-1] for r in rows), np.float32).reshape(len(rows), -1) @ q
        out = []
        for j in np.argsort(-scores, kind="stable")[:k]:
            if min_score is not None and scores[j] < min_score:
                break
            out.append(Record(*rows[j][:-1], score=float(scores[j])))
        return out

    def records(self, task: str | None = None) -> Iterator[Record]:
        """All records (optionally of one task), oldest first; read in chunks, lock released between."""
        where, args = ("AND t.name = ?", [task]) if task is not None else ("", [])
        last = 0
        while True:
            with self._lock, self._errors():
                rows = self.conn.execute(f"SELECT {_COLS} FROM records r JOIN tasks t ON t.id = r.task_id "
                                         f"WHERE r.id > ? {where} ORDER BY r.id LIMIT 1000", [last, *args]).fetchall()
            if not rows:
                return
            last = rows[-1][0]
            yield from (Record(*row) for row in rows)

    def embeddings(self, ids: Sequence[int]) -> np.ndarray:
        """`(N, D)` stored vectors of the given record ids, in order."""
        with self._lock, self._errors():
            got = dict(self.conn.execute(f"SELECT id, embedding FROM records WHERE id IN ({','.join('?' * len(ids))})",
                                         list(ids)).fetchall())
        return np.stack([np.frombuffer(got[i], np.float32) for i in ids]) if len(ids) else np.zeros((0, 0), np.float32)

    def __len__(self) -> int:
        with self._lock, self._errors():
            return int(self.conn.execute("SELECT COUNT(*) FROM records").fetchone()[0])

    def stats(self) -> dict[str, Any]:
        """Counts per task and source, embedder, file size, time range, index kind."""
        with self._lock, self._errors():
            conn = self.conn
            meta = self._meta(conn)
            n, seen, t0, t1 = conn.execute("SELECT COUNT(*), COALESCE(SUM(count), 0), MIN(created_at), MAX(last_seen) FROM records").fetchone()
            per_task = dict(conn.execute("SELECT t.name, COUNT(*) FROM records r JOIN tasks t ON t.id = r.task_id GROUP BY t.name"))
            per_source = dict(conn.execute("SELECT source, COUNT(*) FROM records GROUP BY source"))
        size = sum(p.stat().st_size for p in (self.path, Path(f"{self.path}-wal")) if p.exists())
        return {"path": str(self.path), "records": int(n), "pairs_seen": int(seen), "tasks": per_task, "sources": per_source,
                "embedding_model": meta.get("embedding_model"), "dim": int(meta["dim"]) if "dim" in meta else None,
                "oldest": t0, "newest": t1, "bytes": size, "index_file": str(self.index_path) if self.index_path.exists() else None}

    # ---- maintenance (export / import / prune live in memory.io to keep this module small) ---------
    def export_jsonl(self, path: str | os.PathLike[str], task: str | None = None, embeddings: bool = True) -> int:
        return _export_jsonl(self, path, task=task, embeddings=embeddings)

    def import_jsonl(self, path: str | os.PathLike[str]) -> AddReport:
        return _import_jsonl(self, path)

    def prune(self, max_records: int | None = None, older_than_s: float | None = None, task: str | None = None,
              source: str | None = None, dry_run: bool = False) -> int:
        return _prune(self, max_records=max_records, older_than_s=older_than_s, task=task, source=source, dry_run=dry_run)


def log_size(path: str | os.PathLike[str]) -> dict[str, Any]:
    """`{"records", "pairs_seen", "bytes"}` of the execution log at `path` (all 0 when it does not
    exist yet: a Reflector arm's first run starts from an empty log). Opens it read-only."""
    p = Path(path)
    if not p.exists() or p.stat().st_size == 0:
        return {"records": 0, "pairs_seen": 0, "bytes": 0}
    log = ExecutionLog(p, embedder=None, read_only=True)
    try:
        st = log.stats()
    finally:
        log.close()
    return {"records": st["records"], "pairs_seen": st["pairs_seen"], "bytes": st["bytes"]}
