"""Top-k cosine search over the execution log's embeddings.

Vectors are L2-normalised, so cosine = inner product. One :class:`VectorIndex` per task (the
Reflector retrieves within the current task), grouped by :class:`GroupedIndex`, which merges
per-task results for task-agnostic queries. Each index is exact numpy brute force while small
and switches to a faiss IVF index with 8-bit scalar quantisation (`IVF{nlist},SQ8`, ~D bytes a
vector) once it holds `ann_threshold` vectors; later vectors are added to it incrementally.
(4-bit PQ fast-scan scans ~4x faster, but its scores are too coarse to rank the many
near-equal neighbours of a paraphrase-heavy log, even re-ranking 4k candidates exactly.)
The whole grouped index can be saved next to the store and loaded back, so a large log is not
re-indexed at every start (see `ExecutionLog`).
"""

from __future__ import annotations

import io
import json
import os
from typing import Any

import numpy as np

from guides_pl.atomic import atomic_output

__all__ = ["INDEX_FORMAT", "GroupedIndex", "VectorIndex", "normalize"]

# Bump when the IVF layout rule (nlist, quantiser) changes: a saved index of another format is rebuilt.
INDEX_FORMAT = 1  # IVF{sqrt(N)},SQ8


def normalize(x: np.ndarray) -> np.ndarray:
    """Row-wise L2 normalisation of `(N, D)` (or `(D,)`) float32; zero rows stay zero."""
    x = np.asarray(x, dtype=np.float32)
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.maximum(n, 1e-12)


def _faiss() -> Any:
    from guides_pl.extras import require

    return require("faiss")


class VectorIndex:
    """Inner-product top-k over `(N, D)` normalised vectors with int64 ids.

    Args:
        dim: D.
        ann_threshold: size at which the exact index is replaced by faiss IVF-SQ8.
        nprobe: IVF lists scanned per query (recall/speed trade-off).
    """

    def __init__(self, dim: int, ann_threshold: int = 50_000, nprobe: int = 8) -> None:
        self.dim = int(dim)
        self.ann_threshold = int(ann_threshold)
        self.nprobe = int(nprobe)
        # Exact mode: capacity-doubling buffers, so one-row adds cost O(1) amortised.
        self._id_buf = np.zeros(0, np.int64)
        self._vec_buf = np.zeros((0, self.dim), np.float32)
        self._n = 0
        self._ann: Any = None
        self._n_ann = 0
        self._n_planned = 0  # the size the IVF lists were chosen for

    def __len__(self) -> int:
        return self._n_ann if self._ann is not None else self._n

    @property
    def _ids(self) -> np.ndarray:
        return self._id_buf[: self._n]

    @property
    def _vecs(self) -> np.ndarray:
        return self._vec_buf[: self._n]

    @property
    def is_ann(self) -> bool:
        return self._ann is not None

    def add(self, ids: np.ndarray, vecs: np.ndarray) -> None:
        """Add `(N,)` int64 ids with `(N, D)` normalised float32 vectors."""
        ids = np.asarray(ids, np.int64).reshape(-1)
        vecs = np.ascontiguousarray(vecs, np.float32).reshape(-1, self.dim)
        if len(ids) != len(vecs):
            raise ValueError(f"{len(ids)} ids for {len(vecs)} vectors")
        if not len(ids):
            return
        if self._ann is not None:
            self._ann.add_with_ids(vecs, ids)
            self._n_ann += len(ids)
            return
        need = self._n + len(ids)
        if need > len(self._id_buf):
            cap = max(need, 2 * len(self._id_buf), 1024)
            self._id_buf = np.concatenate([self._ids, np.zeros(cap - self._n, np.int64)])
            self._vec_buf = np.concatenate([self._vecs, np.zeros((cap - self._n, self.dim), np.float32)])
        self._id_buf[self._n : need] = ids
        self._vec_buf[self._n : need] = vecs
        self._n = need
        if self._n >= self.ann_threshold:
            self._build_ann()

    def set_nprobe(self, nprobe: int) -> None:
        """IVF lists scanned per query (recall vs. speed); also used by later (re)builds."""
        self.nprobe = int(nprobe)
        if self._ann is not None:
            self._ann.nprobe = self.nprobe

    @staticmethod
    def nlist_for(n: int) -> int:
        """IVF lists for n vectors: ~sqrt(N), so a probe scans ~sqrt(N) vectors per list."""
        return int(np.clip(np.sqrt(max(n, 1)), 64, 8192))

    @classmethod
    def train_size(cls, n: int) -> int:
        """Training sample for n vectors (faiss wants >= 39 points per list)."""
        return min(n, 40 * cls.nlist_for(n))

    @property
    def needs_retrain(self) -> bool:
        """True once the IVF holds 8x the vectors its lists were sized for (rebuild from the store)."""
        return self._ann is not None and self._n_ann > 8 * self._n_planned

    def init_ann(self, sample: np.ndarray, expected_n: int) -> None:
        """Replace this index with an empty IVF-SQ8 trained on `sample (S, D)`, sized for `expected_n`."""
        faiss = _faiss()
        sample = np.ascontiguousarray(sample, np.float32)
        nlist = max(1, min(self.nlist_for(expected_n), len(sample) // 39))
        index = faiss.index_factory(self.dim, f"IVF{nlist},SQ8", faiss.METRIC_INNER_PRODUCT)
        index.train(sample)
        index.nprobe = self.nprobe
        self._ann, self._n_ann, self._n_planned = index, 0, int(expected_n)
        self._id_buf, self._vec_buf, self._n = np.zeros(0, np.int64), np.zeros((0, self.dim), np.float32), 0

    def _build_ann(self) -> None:
        ids, vecs = self._ids.copy(), self._vecs.copy()
        rng = np.random.default_rng(0)
        self.init_ann(vecs[rng.choice(len(ids), size=self.train_size(len(ids)), replace=False)], len(ids))
        self.add(ids, vecs)

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-k by inner product.

        Args:
            queries: `(Q, D)` normalised float32.
        Returns:
            `(scores (Q, k) float32, ids (Q, k) int64)`, best first; missing slots are
            `(-inf, -1)` when the index holds fewer than k vectors.
        """
        q = np.ascontiguousarray(queries, np.float32).reshape(-1, self.dim)
        scores = np.full((len(q), k), -np.inf, np.float32)
        ids = np.full((len(q), k), -1, np.int64)
        if k <= 0 or len(self) == 0:
            return scores, ids
        if self._ann is not None:
            s, i = self._ann.search(q, k)
            valid = i >= 0
            scores[valid], ids[valid] = s[valid], i[valid]
            return scores, ids
        sims = q @ self._vecs.T  # (Q, N)
        kk = min(k, sims.shape[1])
        top = np.argpartition(sims, sims.shape[1] - kk, axis=1)[:, -kk:] if kk < sims.shape[1] else \
            np.broadcast_to(np.arange(kk), (len(q), kk))
        top_s = np.take_along_axis(sims, top, axis=1)
        order = np.argsort(-top_s, axis=1)
        scores[:, :kk] = np.take_along_axis(top_s, order, axis=1)
        ids[:, :kk] = self._ids[np.take_along_axis(top, order, axis=1)]
        return scores, ids

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that :meth:`from_state` restores (faiss index serialised to uint8)."""
        if self._ann is not None:
            return {"ann": _faiss().serialize_index(self._ann), "n_ann": np.array(self._n_ann),
                    "n_planned": np.array(self._n_planned)}
        return {"ids": self._ids.copy(), "vecs": self._vecs.copy()}

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray], dim: int, ann_threshold: int, nprobe: int) -> VectorIndex:
        index = cls(dim, ann_threshold, nprobe)
        if "ann" in state:
            index._ann = _faiss().deserialize_index(state["ann"])
            index._ann.nprobe = nprobe
            index._n_ann, index._n_planned = int(state["n_ann"]), int(state["n_planned"])
        else:
            index._id_buf, index._vec_buf = state["ids"].astype(np.int64), state["vecs"].astype(np.float32)
            index._n = len(index._id_buf)
        return index


class GroupedIndex:
    """One :class:`VectorIndex` per group (task id); search within a group or across all."""

    def __init__(self, dim: int, ann_threshold: int = 50_000, nprobe: int = 8) -> None:
        self.dim, self.ann_threshold, self.nprobe = int(dim), int(ann_threshold), int(nprobe)
        self.groups: dict[int, VectorIndex] = {}

    def __len__(self) -> int:
        return sum(len(g) for g in self.groups.values())

    def set_nprobe(self, nprobe: int) -> None:
        self.nprobe = int(nprobe)
        for g in self.groups.values():
            g.set_nprobe(nprobe)

    def add(self, ids: np.ndarray, vecs: np.ndarray, groups: np.ndarray) -> None:
        """`(N,)` ids, `(N, D)` normalised vectors, `(N,)` int group ids."""
        ids, groups = np.asarray(ids, np.int64), np.asarray(groups, np.int64)
        vecs = np.asarray(vecs, np.float32).reshape(-1, self.dim)
        for g in np.unique(groups):
            sel = groups == g
            if int(g) not in self.groups:
                self.groups[int(g)] = VectorIndex(self.dim, self.ann_threshold, self.nprobe)
            self.groups[int(g)].add(ids[sel], vecs[sel])

    def search(self, query: np.ndarray, k: int, group: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Top-k for one `(D,)` query: `(scores (<=k,), ids (<=k,))`, best first, no padding."""
        if group is not None:
            parts = [self.groups[group].search(query, k)] if group in self.groups else []
        else:
            parts = [g.search(query, k) for g in self.groups.values()]
        if not parts:
            return np.zeros(0, np.float32), np.zeros(0, np.int64)
        scores = np.concatenate([s[0] for s, _ in parts])
        ids = np.concatenate([i[0] for _, i in parts])
        keep = ids >= 0
        scores, ids = scores[keep], ids[keep]
        order = np.argsort(-scores, kind="stable")[:k]
        return scores[order], ids[order]

    def save(self, path: str | os.PathLike[str], meta: dict[str, Any]) -> None:
        """Write to `path` atomically (temp file + rename); `meta` is stored as JSON."""
        arrays: dict[str, np.ndarray] = {"meta": np.frombuffer(json.dumps(meta).encode(), np.uint8)}
        for g, index in self.groups.items():
            for key, value in index.state().items():
                arrays[f"{g}/{key}"] = np.asarray(value)
        with atomic_output(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())

    @classmethod
    def load(cls, path: str | os.PathLike[str], ann_threshold: int, nprobe: int) -> tuple[GroupedIndex, dict[str, Any]]:
        """Inverse of :meth:`save`: `(index, meta)`."""
        with open(path, "rb") as f:
            data = np.load(io.BytesIO(f.read()), allow_pickle=False)
            meta = json.loads(bytes(data["meta"]).decode())
            out = cls(int(meta["dim"]), ann_threshold, nprobe)
            states: dict[int, dict[str, np.ndarray]] = {}
            for key in data.files:
                if "/" in key:
                    g, name = key.split("/", 1)
                    states.setdefault(int(g), {})[name] = data[key]
        for g, state in states.items():
            out.groups[g] = VectorIndex.from_state(state, out.dim, ann_threshold, nprobe)
        return out, meta
