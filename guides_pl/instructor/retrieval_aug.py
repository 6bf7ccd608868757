"""Retrieval-augmented fine-tuning: training prompts that carry retrieved (condition, action) examples.

The Reflector re-prompts the Instructor with the top-k pairs of an execution log. An Instructor
never trained with examples in its prompt ignores them (issue 34: 135 of 150 reflective episodes
unchanged). Here a share of training prompts carry k examples, retrieved from a pool built from
the *other* training demos (a pair seen only in the frame's own demo is never shown), of one of
three kinds:

* ``right``: pairs with the label's phase verb, nearest to the frame's (condition, action) (an
  exact copy of the label's action ranks first when another demo has one);
* ``wrong``: pairs with another verb, nearest to the frame's condition (a similar situation, a
  different action: what a misleading retrieval looks like);
* ``irrelevant``: pairs with another verb drawn at random (of any task).

The answer stays the frame's own label, so the model learns to copy an example when it fits and
to keep to the image and state when it does not. Example text comes from training labels, so the
tiny tokenizer (built from those labels) knows every word of it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from torch.utils.data import Dataset

from guides_pl.instructor.labelers import action_verb
from guides_pl.instructor.prompt import format_examples_text

__all__ = ["KINDS", "ExamplePool", "RetrievalAugmentation", "RetrievalAugmentedDataset"]

KINDS = ("right", "wrong", "irrelevant")
_WORD = re.compile(r"[a-z]+")


@dataclass(frozen=True)
class RetrievalAugmentation:
    """How training prompts carry examples.

    Attributes:
        share: fraction of training prompts with examples (0: plain fine-tuning).
        k: examples per augmented prompt.
        wrong_rate, irrelevant_rate: of the augmented prompts, the shares whose examples are
            wrong or irrelevant; the rest get right ones.
        seed: the draws are a function of (seed, sample index, how often it was drawn).
    """

    share: float = 0.0
    k: int = 2
    wrong_rate: float = 0.15
    irrelevant_rate: float = 0.15
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("share", "wrong_rate", "irrelevant_rate"):
            v = getattr(self, name)
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"retrieval_{name} must lie in [0, 1], got {v!r}")
        if self.wrong_rate + self.irrelevant_rate > 1.0:
            raise ValueError(f"retrieval_wrong_rate + retrieval_irrelevant_rate must be <= 1, got "
                             f"{self.wrong_rate} + {self.irrelevant_rate}")
        if isinstance(self.k, bool) or int(self.k) != self.k or self.k < 1:
            raise ValueError(f"retrieval_k must be a whole number >= 1, got {self.k!r}")

    def draw_kind(self, rng: np.random.Generator) -> str | None:
        """None (a plain prompt) or one of KINDS."""
        if rng.random() >= self.share:
            return None
        u = rng.random()
        return "wrong" if u < self.wrong_rate else "irrelevant" if u < self.wrong_rate + self.irrelevant_rate else "right"


class ExamplePool:
    """The distinct (condition, action) pairs of some demos, each with the demos it occurs in.

    Args:
        samples: dicts with `condition`, `next_action`, `task`, `demo` and `file` (the
            `InstructionDataset` samples of the training demos).
    """

    def __init__(self, samples: Iterable[Mapping[str, Any]]) -> None:
        index: dict[tuple[str, str, str], int] = {}
        self.pairs: list[tuple[str, str]] = []
        self.tasks: list[str] = []
        self.owners: list[set[tuple[str, str]]] = []
        for s in samples:
            key = (str(s["task"]), str(s["condition"]), str(s["next_action"]))
            if key not in index:
                index[key] = len(self.pairs)
                self.pairs.append((key[1], key[2]))
                self.tasks.append(key[0])
                self.owners.append(set())
            self.owners[index[key]].add((str(s["file"]), str(s["demo"])))
        if not self.pairs:
            raise ValueError("ExamplePool: no labeled pairs to retrieve from")
        self.verbs = [action_verb(a) for _, a in self.pairs]
        words = sorted({w for c, a in self.pairs for w in _WORD.findall(f"{c} {a}".lower())})
        self._vocab = {w: i for i, w in enumerate(words)}
        self._cond = np.stack([self._vec(c) for c, _ in self.pairs])  # (N, V) unit bag-of-words
        self._pair = np.stack([self._vec(f"{c} {a}") for c, a in self.pairs])

    def __len__(self) -> int:
        return len(self.pairs)

    def _vec(self, text: str) -> np.ndarray:
        v = np.zeros(len(self._vocab), dtype=np.float32)
        for w in _WORD.findall(text.lower()):
            if w in self._vocab:
                v[self._vocab[w]] += 1.0
        n = float(np.linalg.norm(v))
        return v / n if n > 0 else v

    def examples(self, kind: str, condition: str, action: str, task: str, k: int,
                 exclude: tuple[str, str] | None, rng: np.random.Generator | None = None) -> list[tuple[str, str]]:
        """Up to `k` pairs of `kind` for a frame whose situation is `condition` and whose right
        action is `action` (only its phase verb decides right from wrong).

        Args:
            exclude: (file, demo) of the frame: pairs that occur only there are never returned.
            rng: breaks ties (and draws the irrelevant ones); None: first in pool order.
        """
        if kind not in KINDS:
            raise ValueError(f"example kind must be one of {KINDS}, got {kind!r}")
        verb = action_verb(action)
        ok = np.array([not (exclude is not None and own == {exclude}) for own in self.owners], dtype=bool)
        same_verb = np.array([v == verb and verb is not None for v in self.verbs], dtype=bool)
        same_task = np.array([t == task for t in self.tasks], dtype=bool)
        rng = rng if rng is not None else np.random.default_rng(0)
        if kind == "irrelevant":
            cand = np.flatnonzero(ok & ~same_verb)
            return [self.pairs[i] for i in rng.permutation(cand)[:k]]
        if kind == "right":
            cand, score = np.flatnonzero(ok & same_verb & same_task), self._pair @ self._vec(f"{condition} {action}")
        else:
            cand, score = np.flatnonzero(ok & ~same_verb & same_task), self._cond @ self._vec(condition)
        if len(cand) == 0:
            return []
        jitter = rng.random(len(cand)) * 1e-3  # near-equal scores: a varied pick, not always the first
        order = cand[np.argsort(-(score[cand] + jitter), kind="stable")]
        return [self.pairs[i] for i in order[:k]]


class RetrievalAugmentedDataset(Dataset):
    """A training set whose samples gain `extra_context` (formatted examples, or None) and
    `retrieval` (the kind drawn, or "none").

    Args:
        base: a dataset of `InstructionDataset` samples (with `file`).
        pool: where examples come from (built from the training demos).
        aug: share, k and kind rates.
    """

    def __init__(self, base: Sequence[Mapping[str, Any]], pool: ExamplePool, aug: RetrievalAugmentation) -> None:
        self.base, self.pool, self.aug = base, pool, aug
        self._draws: dict[int, int] = {}  # per index: a new draw each epoch, same run same draws

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, i: int) -> dict[str, Any]:
        s = dict(self.base[i])
        n = self._draws.get(i, 0)
        self._draws[i] = n + 1
        rng = np.random.default_rng([self.aug.seed, i, n])
        kind = self.aug.draw_kind(rng)
        pairs = [] if kind is None else self.pool.examples(
            kind, s["condition"], s["next_action"], s["task"], self.aug.k, (str(s["file"]), str(s["demo"])), rng)
        s["extra_context"] = format_examples_text(pairs) if pairs else None
        s["retrieval"] = kind if pairs else "none"
        return s
