"""A toy rollout worker for the scheduler's tests: `worker_main`'s pipe protocol around an episode
that is a few draws from `random.Random(seed)`, with failures to order. Imported by name in
spawned workers (tests/ must be on their path); it imports only `guides_pl.evaluation.results`."""

from __future__ import annotations

import os
import random
import time
from pathlib import Path
from typing import Any

from guides_pl.evaluation.results import EpisodeResult


def toy_episode(index: int, seed: int, worker: int) -> EpisodeResult:
    """An episode that depends on its seed alone, as a real one does."""
    rng = random.Random(seed)
    length = rng.randint(1, 50)
    return EpisodeResult(index=index, seed=seed, worker=worker, success=rng.random() < 0.5, length=length,
                         episode_return=sum(rng.random() for _ in range(length)), reason="toy")


def toy_main(wid: int, conn: Any, marker_dir: str, fail_episode: int, how: str, once: bool) -> None:
    """`worker_main`'s protocol with a toy episode. Episode `fail_episode` fails the way `how` says
    ("die": the process exits; "hang": it sleeps), once if `once` (a marker file per episode
    remembers, holding the failing pid), else every time; `how="no_start"` exits before ready."""
    if how == "no_start":
        os._exit(4)
    conn.send(("ready", os.getpid()))
    while (msg := conn.recv()) is not None:
        index, seed, _video = msg
        marker = Path(marker_dir) / f"failed_{index}"
        if index == fail_episode and not (once and marker.exists()):
            marker.write_text(str(os.getpid()))
            if how == "die":
                os._exit(3)  # as a segfault or an OOM kill would: no result, no cleanup
            time.sleep(600)
        conn.send(("result", toy_episode(index, seed, wid).to_dict()))
