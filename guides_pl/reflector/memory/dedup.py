"""Deduplication of the execution log's pairs: which new pairs fold into which records.

Two near-identical (condition, action) pairs of one task are stored once and their record's
`count` grows. A pair is a duplicate when its normalised text (case, whitespace, end
punctuation) matches, or when its embedding's cosine to a stored pair, or to an earlier new pair
of the same write, is at least the threshold. Pure functions: the store gathers the candidates
(hash lookups, one nearest neighbour per pair) and applies the plan in its transaction.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["MergePlan", "plan_merges", "text_hash"]


def _normalize_text(s: str) -> str:
    return re.sub(r"\s+", " ", s.lower()).strip().rstrip(".!?;, ")


def text_hash(condition: str, action: str) -> str:
    """Exact-duplicate key: sha1 of the normalised (case, whitespace, end punctuation) pair."""
    return hashlib.sha1(f"{_normalize_text(condition)}\x1f{_normalize_text(action)}".encode()).hexdigest()


@dataclass
class MergePlan:
    """`new`: positions of the pairs that become rows; `target[j]`: `("old", record id)` or
    `("new", position of the new row)` for pair j; `counts`: occurrences per target."""

    new: list[int]
    target: list[tuple[str, int]]
    counts: dict[tuple[str, int], int]

    @property
    def old_counts(self) -> dict[int, int]:
        """Record id -> how many pairs of this write folded into it."""
        return {ref: c for (kind, ref), c in self.counts.items() if kind == "old"}


def plan_merges(hashes: Sequence[str], vecs: np.ndarray, existing: Mapping[str, int], near_s: np.ndarray,
                near_i: np.ndarray, threshold: float | None) -> MergePlan:
    """Decide per pair: merge into a stored record, into an earlier new pair of this write, or insert.

    Args:
        hashes: `(N,)` :func:`text_hash` of each pair.
        vecs: `(N, D)` normalised embeddings.
        existing: text hash -> record id of the task's stored pairs with those hashes.
        near_s, near_i: `(N, 1)` cosine and id of each pair's nearest stored pair (-inf, -1: none).
        threshold: cosine at or above which a pair is a duplicate; None: exact text only.
    """
    new: list[int] = []
    target: list[tuple[str, int]] = []
    seen_hash: dict[str, int] = {}
    for j, h in enumerate(hashes):
        if h in existing:
            target.append(("old", existing[h]))
        elif h in seen_hash:
            target.append(("new", seen_hash[h]))
        elif threshold is not None and near_s[j, 0] >= threshold:
            target.append(("old", int(near_i[j, 0])))
        else:
            if threshold is not None and new:
                sims = vecs[new] @ vecs[j]
                best = int(np.argmax(sims))
                if sims[best] >= threshold:
                    target.append(("new", new[best]))
                    continue
            seen_hash[h] = j
            new.append(j)
            target.append(("new", j))
    counts: dict[tuple[str, int], int] = {}  # a new row counts itself
    for t in target:
        counts[t] = counts.get(t, 0) + 1
    return MergePlan(new, target, counts)
