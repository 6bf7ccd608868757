"""The execution log M_task: the Reflector's lifelong memory of successful (condition, action) pairs.

One SQLite file (stdlib `sqlite3`, WAL journal, busy timeout) shared by any number of processes:
every write is one `BEGIN IMMEDIATE` transaction, so a crash loses at most the transaction in
flight and concurrent writers never lose each other's records. Each record holds its task, the
pair, its embedding (float32 blob) and provenance (run id, episode, step, time, source).

Near-identical pairs are stored once (their `count` grows): first an exact hash of the normalised
text within the task, then cosine >= `dedup_threshold` against the task's stored pairs. Retrieval
is top-k cosine through :class:`~guides_pl.reflector.index.GroupedIndex` (exact while small, faiss
IVF when large), kept in sync incrementally from the store and saved beside it
(`<store>.index.npz`) so a large log is not re-indexed at every start.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import random
import re
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.reflector.embed import SentenceEncoder, embedder_name, pair_text
from guides_pl.reflector.index import GroupedIndex, normalize

__all__ = ["AddReport", "ExecutionLog", "ExecutionLogError", "Record", "SOURCES"]

FORMAT = "guides-pl-execution-log"
SCHEMA_VERSION = 1
SOURCES = ("instructor", "reflector")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE);
CREATE TABLE IF NOT EXISTS records (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    task_id INTEGER NOT NULL REFERENCES tasks(id),
    condition TEXT NOT NULL,
    action TEXT NOT NULL,
    text_hash TEXT NOT NULL,
    embedding BLOB NOT NULL,
    source TEXT NOT NULL,
    run_id TEXT, episode INTEGER, step INTEGER,
    created_at REAL NOT NULL,
    last_seen REAL NOT NULL,
    count INTEGER NOT NULL DEFAULT 1,
    UNIQUE (task_id, text_hash)
);
CREATE INDEX IF NOT EXISTS records_last_seen ON records(last_seen);
"""
_COLS = "r.id, t.name, r.condition, r.action, r.source, r.run_id, r.episode, r.step, r.created_at, r.last_seen, r.count"


class ExecutionLogError(RuntimeError):
    """The store is unusable (corrupt, not an execution log, incompatible); names the file."""


@dataclass
class Record:
    """One stored pair. `score` is the cosine to the query when it came from :meth:`ExecutionLog.search`."""

    id: int
    task: str
    condition: str
    action: str
    source: str
    run_id: str | None
    episode: int | None
    step: int | None
    created_at: float
    last_seen: float
    count: int
    score: float | None = None


@dataclass
class AddReport:
    added: int = 0
    merged: int = 0  # duplicates folded into an existing record (its count grew)
    ids: list[int] = field(default_factory=list)


def _normalize_text(s: str) -> str:
    return re.sub(r"\s+", " ", s.lower()).strip().rstrip(".!?;, ")


def text_hash(condition: str, action: str) -> str:
    """Exact-duplicate key: sha1 of the normalised (case, whitespace, end punctuation) pair."""
    return hashlib.sha1(f"{_normalize_text(condition)}\x1f{_normalize_text(action)}".encode()).hexdigest()


class ExecutionLog:
    """A persistent, process-safe store of (condition, action) pairs with top-k retrieval.

    Args:
        path: the SQLite file; created (with its folder) when missing. An existing file that is
            not a valid execution log raises :class:`ExecutionLogError` and is left untouched.
        embedder: `texts -> (N, D)`; default the packaged all-MiniLM-L6-v2, loaded on first use.
        dedup_threshold: cosine at or above which a pair of the same task is a duplicate
            (None: exact-text dedup only).
        ann_threshold: per-task size at which search switches from numpy to faiss IVF.
        busy_timeout_s: how long a writer waits for another's transaction.
        read_only: open without creating or writing anything (CLI `stats`/`export`).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        embedder: Callable[[Sequence[str]], np.ndarray] | None = None,
        dedup_threshold: float | None = 0.95,
        ann_threshold: int = 50_000,
        nprobe: int = 16,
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
        uri = f"file:{self.path.resolve()}{'?mode=ro' if self.read_only else ''}"
        conn = sqlite3.connect(uri, uri=True, timeout=self.busy_timeout_s, isolation_level=None, check_same_thread=False)
        with self._errors(conn):
            conn.execute(f"PRAGMA busy_timeout={int(self.busy_timeout_s * 1000)}")
            if existed:
                self._validate(conn)
            if not self.read_only:
                conn.execute("PRAGMA journal_mode=WAL")
                conn.execute(f"PRAGMA synchronous={self.synchronous}")
                if not existed or not self._meta(conn):
                    self._create(conn)
        return conn

    def _validate(self, conn: sqlite3.Connection) -> None:
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if not tables and not self.read_only:
            return  # an empty SQLite file: initialise it
        meta = self._meta(conn) if "meta" in tables else {}
        if meta.get("format") != FORMAT:
            raise ExecutionLogError(f"{self.path}: a SQLite database but not a guides-pl execution log (tables: {sorted(tables)})")
        if int(meta.get("schema_version", -1)) > SCHEMA_VERSION:
            raise ExecutionLogError(f"{self.path}: schema_version {meta['schema_version']} is newer than this guides-pl ({SCHEMA_VERSION})")
        if self.path.stat().st_size <= 256 << 20:
            bad = conn.execute("PRAGMA quick_check(1)").fetchone()[0]
            if bad != "ok":
                raise ExecutionLogError(f"{self.path}: corrupt execution log (SQLite quick_check: {bad}); the file was left untouched")

    def _create(self, conn: sqlite3.Connection) -> None:
        conn.execute("BEGIN IMMEDIATE")
        try:
            for stmt in _SCHEMA.split(";"):
                if stmt.strip():
                    conn.execute(stmt)
            defaults = {"format": FORMAT, "schema_version": str(SCHEMA_VERSION), "store_uid": uuid.uuid4().hex,
                        "generation": "0", "created_at": str(time.time())}
            conn.executemany("INSERT OR IGNORE INTO meta(key, value) VALUES (?, ?)", list(defaults.items()))
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise

    @staticmethod
    def _meta(conn: sqlite3.Connection) -> dict[str, str]:
        try:
            return dict(conn.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.OperationalError:
            return {}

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
            self._begin_immediate(conn)
            try:
                yield conn
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                self._index = None  # it may hold rows of the rolled-back transaction
                raise

    def _begin_immediate(self, conn: sqlite3.Connection) -> None:
        # SQLite's own busy handler sleeps up to 100 ms between tries, leaving the lock idle under
        # contention; retrying with short random sleeps keeps concurrent writers ~10x faster.
        deadline = time.monotonic() + self.busy_timeout_s
        conn.execute("PRAGMA busy_timeout=0")
        try:
            while True:
                try:
                    conn.execute("BEGIN IMMEDIATE")
                    return
                except sqlite3.OperationalError as err:
                    if ("locked" not in str(err) and "busy" not in str(err)) or time.monotonic() > deadline:
                        raise
                    time.sleep(random.uniform(0.0005, 0.003))
        finally:
            conn.execute(f"PRAGMA busy_timeout={int(self.busy_timeout_s * 1000)}")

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
        report = AddReport()
        with self.transaction() as conn:
            self._check_embedder(conn, vecs.shape[1])
            tid = self._task_id(conn, task, create=True)
            index = self._sync(conn)
            for (cond, act), src, step, vec in zip(pairs, sources, steps, vecs, strict=True):
                h = text_hash(cond, act)
                row = conn.execute("SELECT id FROM records WHERE task_id = ? AND text_hash = ?", (tid, h)).fetchone()
                dup = int(row[0]) if row else None
                if dup is None and self.dedup_threshold is not None:
                    s, i = index.search(vec, 1, group=tid)
                    if len(i) and s[0] >= self.dedup_threshold:
                        dup = int(i[0])
                if dup is not None:
                    conn.execute("UPDATE records SET count = count + 1, last_seen = ? WHERE id = ?", (now, dup))
                    report.merged += 1
                    report.ids.append(dup)
                    continue
                cur = conn.execute(
                    "INSERT INTO records(task_id, condition, action, text_hash, embedding, source, run_id, episode, step,"
                    " created_at, last_seen) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (tid, cond, act, h, vec.astype(np.float32).tobytes(), src, run_id, episode, step, now, now),
                )
                rid = int(cur.lastrowid)
                index.add(np.array([rid]), vec[None], np.array([tid]))
                self._synced_id = max(self._synced_id, rid)
                report.added += 1
                report.ids.append(rid)
        return report

    # ---- index -------------------------------------------------------------------------------------
    def _generation(self, conn: sqlite3.Connection) -> int:
        row = conn.execute("SELECT value FROM meta WHERE key = 'generation'").fetchone()
        return int(row[0]) if row else 0

    def _sync(self, conn: sqlite3.Connection) -> GroupedIndex:
        """Bring the in-memory index up to date with the store (new rows only, unless pruned)."""
        gen = self._generation(conn)
        if self._index is None or gen != self._synced_gen:
            self._index, self._synced_id, self._saved_id = None, 0, 0
            if self.index_path.exists():
                self._try_load_index(gen)
            if self._index is None:
                dim = int(self._meta(conn).get("dim", 0) or 0) or int(getattr(self.embedder, "dim", 384))
                self._index = GroupedIndex(dim, self.ann_threshold, self.nprobe)
            self._synced_gen = gen
        while True:  # chunked, so a first sync of a 1M-row store does not hold every blob at once
            rows = conn.execute("SELECT id, task_id, embedding FROM records WHERE id > ? ORDER BY id LIMIT 100000",
                                (self._synced_id,)).fetchall()
            if not rows:
                return self._index
            ids = np.fromiter((r[0] for r in rows), np.int64, len(rows))
            groups = np.fromiter((r[1] for r in rows), np.int64, len(rows))
            vecs = np.frombuffer(b"".join(r[2] for r in rows), np.float32).reshape(len(rows), -1)
            self._index.add(ids, vecs, groups)
            self._synced_id = int(ids[-1])

    def _try_load_index(self, gen: int) -> None:
        meta = self._meta(self.conn)
        try:
            index, saved = GroupedIndex.load(self.index_path, self.ann_threshold, self.nprobe)
        except Exception:  # a stale or partial sidecar is only a cache: rebuild from the store
            return
        if saved.get("store_uid") == meta.get("store_uid") and saved.get("generation") == gen:
            self._index, self._synced_id = index, int(saved["max_id"])
            self._saved_id = self._synced_id

    def save_index(self) -> Path:
        """Write the search index beside the store (`<store>.index.npz`) for fast reopening."""
        with self._lock, self._errors():
            index = self._sync(self.conn)
            meta = self._meta(self.conn)
            index.save(self.index_path, {"store_uid": meta.get("store_uid"), "generation": self._synced_gen,
                                         "max_id": self._synced_id, "dim": index.dim})
            self._saved_id = self._synced_id
        return self.index_path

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
            _, ids = self._sync(conn).search(q, k, group=tid)
            if not len(ids):
                return []
            marks = ",".join("?" * len(ids))
            rows = conn.execute(f"SELECT {_COLS}, r.embedding FROM records r JOIN tasks t ON t.id = r.task_id "
                                f"WHERE r.id IN ({marks})", [int(i) for i in ids]).fetchall()
        out = []
        for row in rows:
            rec = Record(*row[:-1])
            rec.score = float(np.frombuffer(row[-1], np.float32) @ q)
            if min_score is None or rec.score >= min_score:
                out.append(rec)
        return sorted(out, key=lambda r: -r.score)

    def records(self, task: str | None = None) -> Iterator[Record]:
        """All records (optionally of one task), oldest first."""
        where, args = ("WHERE t.name = ?", (task,)) if task is not None else ("", ())
        with self._lock, self._errors():
            cur = self.conn.execute(f"SELECT {_COLS} FROM records r JOIN tasks t ON t.id = r.task_id {where} ORDER BY r.id", args)
            for row in cur:
                yield Record(*row)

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

    # ---- maintenance (export / import / prune live in memory_io to keep this module small) ---------
    def export_jsonl(self, path: str | os.PathLike[str], task: str | None = None, embeddings: bool = True) -> int:
        from guides_pl.reflector.memory_io import export_jsonl

        return export_jsonl(self, path, task=task, embeddings=embeddings)

    def import_jsonl(self, path: str | os.PathLike[str]) -> AddReport:
        from guides_pl.reflector.memory_io import import_jsonl

        return import_jsonl(self, path)

    def prune(self, max_records: int | None = None, older_than_s: float | None = None, task: str | None = None,
              source: str | None = None, dry_run: bool = False) -> int:
        from guides_pl.reflector.memory_io import prune

        return prune(self, max_records=max_records, older_than_s=older_than_s, task=task, source=source, dry_run=dry_run)
