"""A rollout policy whose worker process dies mid-episode, once: the killed-worker tests' policy.

`PolicySpec("dying_policy:from_checkpoint", ckpt, {"marker": PATH, "episode": i, "step": t})`
builds the checkpoint's own policy and calls `os._exit` at step t of episode i, unless the marker
file exists; it creates the marker first, so the rerun of the episode (on a fresh worker) runs
through. Its actions are the checkpoint policy's, so its table is the plain policy's. Imported
by name inside the workers: tests/ must be on their path (spawned pool workers inherit sys.path;
a Ray test puts it in the workers' PYTHONPATH)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np


class DyingPolicy:
    def __init__(self, inner: Any, marker: str, episode: int, step: int) -> None:
        self.inner, self.marker, self.die_episode, self.die_step = inner, Path(marker), episode, step
        self.episode, self.t = -1, 0

    def __getattr__(self, name: str) -> Any:  # cameras, image_size, episode_stats ... of the real policy
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()

    def start_episode(self, index: int, seed: int) -> Any:
        self.episode, self.t = index, 0
        start = getattr(self.inner, "start_episode", None)
        return start(index, seed) if start is not None else None

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self.episode == self.die_episode and self.t == self.die_step and not self.marker.exists():
            self.marker.write_text(str(os.getpid()))
            os._exit(3)  # as a segfault or an OOM kill would: no cleanup, no result
        self.t += 1
        return self.inner(obs)


def from_checkpoint(checkpoint: str | None, marker: str, episode: int, step: int, **options: Any) -> DyingPolicy:
    from guides_pl.evaluation.rollout_policy import from_checkpoint as build

    return DyingPolicy(build(checkpoint, **options), marker, episode, step)
