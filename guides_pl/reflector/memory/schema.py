"""The execution log's SQLite layout: schema, records, validation of an existing file, write-lock acquisition.

The bottom of `guides_pl.reflector.memory`: imports nothing from the package.
"""

from __future__ import annotations

import random
import sqlite3
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["FORMAT", "SCHEMA_VERSION", "SOURCES", "AddReport", "ExecutionLogError", "Record", "begin_immediate",
           "create_schema", "read_meta", "validate_store"]

FORMAT = "guides-pl-execution-log"
SCHEMA_VERSION = 1
SOURCES = ("instructor", "reflector", "demo")  # demo: seeded from labeled demos (memory.seed)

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


class ExecutionLogError(RuntimeError):
    """The store is unusable (corrupt, not an execution log, incompatible); names the file."""


@dataclass
class Record:
    """One stored pair. `score` is the cosine to the query when it came from `ExecutionLog.search`."""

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
    pruned: int = 0  # records dropped afterwards to keep the log within its cap


def read_meta(conn: sqlite3.Connection) -> dict[str, str]:
    try:
        return dict(conn.execute("SELECT key, value FROM meta").fetchall())
    except sqlite3.OperationalError:
        return {}


def validate_store(conn: sqlite3.Connection, path: Path, read_only: bool) -> None:
    """Raise ExecutionLogError (naming `path`) unless `conn` is a readable guides-pl execution log."""
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    if not tables and not read_only:
        return  # an empty SQLite file: initialise it
    meta = read_meta(conn) if "meta" in tables else {}
    if meta.get("format") != FORMAT:
        raise ExecutionLogError(f"{path}: a SQLite database but not a guides-pl execution log (tables: {sorted(tables)})")
    if int(meta.get("schema_version", -1)) > SCHEMA_VERSION:
        raise ExecutionLogError(f"{path}: schema_version {meta['schema_version']} is newer than this guides-pl ({SCHEMA_VERSION})")
    if path.stat().st_size <= 256 << 20:
        bad = conn.execute("PRAGMA quick_check(1)").fetchone()[0]
        if bad != "ok":
            raise ExecutionLogError(f"{path}: corrupt execution log (SQLite quick_check: {bad}); the file was left untouched")


def create_schema(conn: sqlite3.Connection) -> None:
    """Create the tables and the meta defaults (idempotent; safe against a concurrent creator)."""
    begin_immediate(conn, 60.0)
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


def begin_immediate(conn: sqlite3.Connection, timeout_s: float) -> None:
    """`BEGIN IMMEDIATE`, retried with short random sleeps for up to `timeout_s`."""
    # SQLite's own busy handler backs off to 100 ms sleeps, which can leave the lock idle while
    # writers wait; short random sleeps hand it over sooner.
    deadline = time.monotonic() + timeout_s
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
        conn.execute(f"PRAGMA busy_timeout={int(timeout_s * 1000)}")
