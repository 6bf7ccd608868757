"""Keeping the execution log's search index in step with its SQLite store (mixed into ExecutionLog).

The index is a cache of the store: rows are added incrementally by id (ids only grow, and
writers are serialised, so "rows with id > last synced" is exact); a prune bumps the store's
`generation`, which makes every process rebuild. Large tasks get an IVF index sized for their
whole count, trained on a sample read by id, and rebuilt when they grow 8x past that size.

A query does not re-check the store: SQLite's `PRAGMA data_version` (a counter in shared memory
that changes only when another connection commits) says whether anything changed, and this
handle's own commits mark the index for one re-sync. Rebuilds run after a write commits (or at
the first query after another process's growth), never inside a write transaction, so a writer
never holds the store's lock while an IVF trains.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.reflector.index import INDEX_FORMAT, GroupedIndex, VectorIndex

__all__ = ["IndexSyncMixin"]


class IndexSyncMixin:
    """Needs from the host: `conn`, `_lock`, `_errors()`, `_meta()`, `embedder`, `index_path`,
    `ann_threshold`, `nprobe`, `_index`, `_synced_id`, `_synced_gen`, `_saved_id`, `_synced_version`."""

    conn: sqlite3.Connection
    index_path: Path
    ann_threshold: int
    nprobe: int
    embedder: Any
    _index: GroupedIndex | None
    _synced_id: int
    _synced_gen: int
    _saved_id: int
    _synced_version: int | None

    def _current_index(self, conn: sqlite3.Connection) -> GroupedIndex:
        """The index, re-synced only when the store changed since the last sync (for queries)."""
        version = int(conn.execute("PRAGMA data_version").fetchone()[0])
        if self._index is None or version != self._synced_version:
            self._sync(conn)
            self._retrain_grown(conn)
            self._synced_version = version  # read before the sync: a commit racing it re-syncs next time
        return self._index

    def _retrain_grown(self, conn: sqlite3.Connection) -> None:
        """Rebuild, from the store, the IVF of every task that grew 8x past the size it was built for."""
        for tid, group in list(self._index.groups.items()):
            if group.needs_retrain:
                self._index.groups[tid] = self._build_group(conn, tid, self._synced_id)

    def _generation(self, conn: sqlite3.Connection) -> int:
        row = conn.execute("SELECT value FROM meta WHERE key = 'generation'").fetchone()
        return int(row[0]) if row else 0

    def _sync(self, conn: sqlite3.Connection) -> GroupedIndex:
        """Bring the in-memory index up to date with the store (new rows only, unless pruned).

        Never rebuilds a grown IVF (see :meth:`_retrain_grown`): this also runs inside writes.
        """
        gen = self._generation(conn)
        prebuilt: set[int] = set()
        upto = 0
        if self._index is None or gen != self._synced_gen:
            self._index, self._synced_id, self._saved_id = None, 0, 0
            if self.index_path.exists():
                self._try_load_index(gen)
            if self._index is None:
                dim = int(self._meta(conn).get("dim", 0) or 0) or int(getattr(self.embedder, "dim", 384))
                self._index = GroupedIndex(dim, self.ann_threshold, self.nprobe)
                # Large tasks get an IVF sized for their whole count, trained on a sample, up front.
                upto = int(conn.execute("SELECT COALESCE(MAX(id), 0) FROM records").fetchone()[0])
                for tid, n in conn.execute("SELECT task_id, COUNT(*) FROM records GROUP BY task_id").fetchall():
                    if n >= self.ann_threshold:
                        self._index.groups[int(tid)] = self._build_group(conn, int(tid), upto)
                        prebuilt.add(int(tid))
            self._synced_gen = gen
        while True:  # chunked, so a first sync of a 1M-row store does not hold every blob at once
            rows = conn.execute("SELECT id, task_id, embedding FROM records WHERE id > ? ORDER BY id LIMIT 100000",
                                (self._synced_id,)).fetchall()
            if not rows:
                break
            self._synced_id = int(rows[-1][0])
            rows = [r for r in rows if not (r[1] in prebuilt and r[0] <= upto)]
            if rows:
                ids = np.fromiter((r[0] for r in rows), np.int64, len(rows))
                groups = np.fromiter((r[1] for r in rows), np.int64, len(rows))
                vecs = np.frombuffer(b"".join(r[2] for r in rows), np.float32).reshape(len(rows), -1)
                self._index.add(ids, vecs, groups)
        return self._index

    def _build_group(self, conn: sqlite3.Connection, tid: int, upto: int) -> VectorIndex:
        """A task's IVF index built from the store: train on a sample, then stream every row in."""
        ids = np.array([r[0] for r in conn.execute("SELECT id FROM records WHERE task_id = ? AND id <= ?", (tid, upto))])
        pick = np.sort(np.random.default_rng(0).choice(ids, size=VectorIndex.train_size(len(ids)), replace=False))
        sample = [np.frombuffer(b, np.float32) for chunk in np.array_split(pick, max(1, len(pick) // 900))
                  for (b,) in conn.execute(f"SELECT embedding FROM records WHERE id IN ({','.join('?' * len(chunk))})",
                                           [int(i) for i in chunk])]
        group = VectorIndex(self._index.dim, self.ann_threshold, self.nprobe)
        group.init_ann(np.stack(sample), expected_n=len(ids))
        last = 0
        while True:
            rows = conn.execute("SELECT id, embedding FROM records WHERE task_id = ? AND id > ? AND id <= ? ORDER BY id "
                                "LIMIT 100000", (tid, last, upto)).fetchall()
            if not rows:
                return group
            last = int(rows[-1][0])
            group.add(np.fromiter((r[0] for r in rows), np.int64, len(rows)),
                      np.frombuffer(b"".join(r[1] for r in rows), np.float32).reshape(len(rows), -1))

    def _try_load_index(self, gen: int) -> None:
        meta = self._meta(self.conn)
        try:
            index, saved = GroupedIndex.load(self.index_path, self.ann_threshold, self.nprobe)
        except Exception:  # a stale or partial sidecar is only a cache: rebuild from the store
            return
        if (saved.get("store_uid") == meta.get("store_uid") and saved.get("generation") == gen
                and saved.get("index_format", 1) == INDEX_FORMAT):  # an older layout (e.g. nlist rule) is rebuilt
            self._index, self._synced_id = index, int(saved["max_id"])
            self._saved_id = self._synced_id

    def save_index(self) -> Path:
        """Write the search index beside the store (`<store>.index.npz`) for fast reopening."""
        with self._lock, self._errors():
            index = self._sync(self.conn)
            meta = self._meta(self.conn)
            index.save(self.index_path, {"store_uid": meta.get("store_uid"), "generation": self._synced_gen,
                                         "max_id": self._synced_id, "dim": index.dim, "index_format": INDEX_FORMAT})
            self._saved_id = self._synced_id
        return self.index_path
