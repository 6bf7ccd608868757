"""The instruction-accuracy sweep (issue 18, item 4): an instruction source made wrong with probability p.

:class:`CorruptedSource` wraps any instruction source (the expert oracle, the Instructor, ...) and
replaces its answer, at each query with probability p, by a *different* label of the task's
label vocabulary: the distinct next-action labels the labeler wrote into the task's demos (so the
wrong instruction is one the AEM saw in training, like an Instructor's mistake, not unseen text).
Whether a query is corrupted and by which label come from an RNG seeded per episode by
(`seed`, episode seed), so an arm is reproducible whatever worker runs which episode.

In an experiment YAML (the rollout options reach `guides_pl.experiments.diagnostics.builder`)::

    - {name: expert_oracle_p25, train_from: guides,
       rollout: {source: expert_oracle, corrupt_p: 0.25, tau_sim: 1.0}}

:func:`sweep_arms` writes these arms for several p. The arm's instruction accuracy is then
1 − p against the wrapped source; each episode's `guidance` stats carry the measured rate
(`corrupt_rate`), read by :func:`guides_pl.experiments.sweep_figure.sweep_points`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.data import schema
from guides_pl.guidance.instructions import InstructionSource, WrappedSource

SWEEP_P = (0.1, 0.25, 0.5)


def task_vocabularies(paths: Sequence[str | Path], field: str = schema.KEY_NEXT_ACTION) -> dict[str, list[str]]:
    """{task description: its distinct stored labels, sorted} over labeled HDF5 files.

    A file without a task description files its labels under "" (used for any task)."""
    import h5py

    out: dict[str, set[str]] = {}
    for path in paths:
        with h5py.File(path, "r") as f:
            data = f[schema.DATA_GROUP]
            task = str(data.attrs.get(schema.ATTR_TASK_DESCRIPTION, ""))
            labels = out.setdefault(task, set())
            for demo in data:
                grp = data[demo]
                if schema.INSTRUCTIONS_GROUP in grp and field in grp[schema.INSTRUCTIONS_GROUP]:
                    labels.update(s.decode() if isinstance(s, bytes) else str(s)
                                  for s in grp[schema.INSTRUCTIONS_GROUP][field][()])
    vocab = {t: sorted(v) for t, v in out.items() if v}
    if not vocab:
        raise ValueError(f"no stored labels 'instructions/{field}' in {[str(p) for p in paths]} (run `guides-pl label`)")
    return vocab


class CorruptedSource(WrappedSource):
    """`inner`'s instruction, replaced by a different vocabulary label with probability `p`.

    Args:
        inner: the wrapped instruction source.
        p: corruption probability per query, in [0, 1].
        vocabulary: the labels to draw wrong ones from: a list (every task) or {task: list}
            (the task's own list; a task not in it uses the union).
        seed: the sweep's seed; the per-episode RNG is seeded by (seed, episode seed).
    """

    def __init__(self, inner: InstructionSource, p: float,
                 vocabulary: Sequence[str] | Mapping[str, Sequence[str]], seed: int = 0) -> None:
        if not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"corrupt_p must lie in [0, 1], got {p}")
        vocab = {str(t): list(v) for t, v in vocabulary.items()} if isinstance(vocabulary, Mapping) \
            else {"": list(vocabulary)}
        union = sorted({x for v in vocab.values() for x in v})
        if len(union) < 2:
            raise ValueError(f"a wrong instruction needs a vocabulary of >= 2 labels, got {union}")
        super().__init__(inner)
        self.p, self.seed = float(p), int(seed)
        self.field = getattr(inner, "field", schema.KEY_NEXT_ACTION)
        self._vocab, self._union = vocab, union
        self._episode = 0
        self._rng = np.random.default_rng([self.seed, 0])
        self.corrupted = 0

    def reset(self) -> None:
        super().reset()
        # without start_episode (a runner that does not call it), episodes count from 0
        self._rng = np.random.default_rng([self.seed, self._episode])
        self._episode += 1
        self.corrupted = 0

    def start_episode(self, index: int, seed: int) -> None:
        """Seed this episode's RNG from the episode seed (called after `reset`)."""
        self._rng = np.random.default_rng([self.seed, int(seed)])
        super().start_episode(index, seed)

    def _answer(self, text: str, task: str) -> str:
        # two uniform draws per query whatever p is and whether it corrupts: the sweep's arms
        # share one stream, so a query corrupted at p = 0.1 is also corrupted at p = 0.25
        u_corrupt, u_label = self._rng.random(2)
        if u_corrupt >= self.p:
            return text
        wrong = [v for v in self._vocab.get(task, self._union) if v != text] or [v for v in self._union if v != text]
        self.corrupted += 1
        return wrong[min(len(wrong) - 1, int(u_label * len(wrong)))]

    def _own_stats(self) -> dict[str, float]:
        return {"corrupt_queries": float(self.corrupted),
                "corrupt_rate": self.corrupted / self.queries if self.queries else 0.0}


def corrupt_source(source: InstructionSource | None, p: float, dataset: str | Sequence[str] | None,
                   seed: int = 0) -> InstructionSource | None:
    """`source` wrapped when p > 0 (the `corrupt_p` diagnostic, `diagnostics.builder`).

    The vocabulary is read from `dataset` (the labeled demos the experiment trains on)."""
    if source is None or not p:
        return source
    paths = [dataset] if isinstance(dataset, str) else list(dataset or [])
    if not paths:
        raise ValueError("corrupt_p needs options['dataset']: the labeled demos whose labels are the vocabulary")
    return CorruptedSource(source, p, task_vocabularies(paths, getattr(source, "field", schema.KEY_NEXT_ACTION)), seed)


def sweep_arms(source: str = "expert_oracle", ps: Sequence[float] = SWEEP_P, reference: str = "guides",
               **rollout: Any) -> list[dict[str, Any]]:
    """Experiment arm dicts `<source>_p10`, ... reusing `reference`'s weights, queried every step."""
    return [{"name": f"{source}_p{round(100 * p):02d}", "train_from": reference,
             "description": f"{source} instructions, each replaced by a wrong label with p = {p}",
             "rollout": {"source": source, "corrupt_p": float(p), "tau_sim": 1.0, **rollout}} for p in ps]
