"""Collect successful scripted-expert demos into a robomimic HDF5 file.

Determinism: attempt k of a run with seed s uses the episode seed `episode_seed(s, k)` for both
the env's initial state and the expert's style. Demos are the first `n_episodes` successful
attempts *in attempt order*, written in that order, so the file's content depends on
(task, n_episodes, seed, cameras, image_size, horizon) only, not on the number of workers.

Workers are `spawn`ed processes (fork would inherit the parent's MuJoCo/EGL and torch state);
each builds its env once and runs attempts as they are handed out, at most two in flight per
worker. They never import torch.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from guides_pl.data import schema

if TYPE_CHECKING:
    from guides_pl.envs.episode import Episode

_WORKER: dict[str, Any] = {}


def episode_seed(seed: int, attempt: int) -> int:
    """Seed of attempt `attempt` of a collection run seeded with `seed` (a 31-bit int)."""
    return int(np.random.SeedSequence([int(seed), int(attempt)]).generate_state(1)[0] >> 1)


def _build(task: str, cameras: tuple[str, ...], image_size: int, variety: float, seed: int) -> dict[str, Any]:
    from guides_pl.envs.experts import get_expert
    from guides_pl.envs.factory import default_env_args, make_env

    expert = get_expert(task, variety=variety)
    env = make_env(default_env_args(task), camera=list(cameras) or None, image_size=image_size, seed=seed)
    return {"env": env, "expert": expert}


def _worker_init(task: str, cameras: tuple[str, ...], image_size: int, variety: float, seed: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and terminates us
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        _WORKER.update(_build(task, cameras, image_size, variety, seed))
    except Exception as err:  # noqa: BLE001 - a raising initializer makes Pool respawn workers forever
        _WORKER["error"] = err


def _worker_run(args: tuple[int, int, int, bool]) -> tuple[int, Any]:
    from guides_pl.envs.episode import run_episode

    if "error" in _WORKER:
        raise RuntimeError(f"worker setup failed: {_WORKER['error']!r}")
    attempt, ep_seed, horizon, record = args
    return attempt, run_episode(_WORKER["env"], _WORKER["expert"], ep_seed, horizon, record=record)


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Let `kill <pid>` unwind like Ctrl-C, so the temp file is removed (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class _Progress:
    """The progress bar (`guides_pl.progress`): demos written / requested, success rate of attempts so far."""

    def __init__(self, task: str, total: int, enabled: bool) -> None:
        from guides_pl.progress import ProgressBar

        self._bar = ProgressBar(f"collect {task}", total, unit="demos", enabled=enabled,
                                fields="success {task.fields[rate]}", initial_fields={"rate": "-"})

    def update(self, done: int, successes: int, attempts: int) -> None:
        if self._bar.enabled:
            self._bar.update(done, rate=f"{successes}/{attempts} ({100.0 * successes / max(attempts, 1):.0f}%)")

    def close(self) -> None:
        self._bar.close()


def iter_attempts(task: str, seed: int, n_attempts: int, workers: int = 1, cameras: tuple[str, ...] = (),
                  image_size: int = 84, horizon: int | None = None, variety: float = 1.0,
                  record: bool = True) -> Iterator[tuple[int, Episode]]:
    """Yield (attempt, Episode) for attempts 0..n_attempts-1 in attempt order, successful or not.

    With `workers > 1` attempts run in a spawn pool, two in flight per worker; closing the
    generator early terminates the pool. `record=False` skips observations (benchmarks)."""
    if workers == 1:
        yield from _attempts_inline(task, tuple(cameras), image_size, variety, seed, horizon, n_attempts, record)
    else:
        yield from _attempts_parallel(task, tuple(cameras), image_size, variety, seed, horizon, n_attempts, workers,
                                      record)


def _attempts_inline(task: str, cameras: tuple[str, ...], image_size: int, variety: float, seed: int,
                     horizon: int | None, max_attempts: int, record: bool) -> Iterator[tuple[int, Episode]]:
    from guides_pl.envs.episode import run_episode

    built = _build(task, cameras, image_size, variety, seed)
    try:
        h = horizon or built["expert"].horizon
        for k in range(max_attempts):
            yield k, run_episode(built["env"], built["expert"], episode_seed(seed, k), h, record=record)
    finally:
        built["env"].close()


def _attempts_parallel(task: str, cameras: tuple[str, ...], image_size: int, variety: float, seed: int,
                       horizon: int | None, max_attempts: int, workers: int,
                       record: bool) -> Iterator[tuple[int, Episode]]:
    from guides_pl.envs.experts import EXPERTS

    h = horizon or EXPERTS[task].horizon
    ctx = mp.get_context("spawn")
    results: queue.Queue = queue.Queue()
    pool = ctx.Pool(workers, initializer=_worker_init, initargs=(task, cameras, image_size, variety, seed))
    try:
        submitted, in_flight, ready, nxt = 0, 0, {}, 0
        while nxt < max_attempts:
            while in_flight < 2 * workers and submitted < max_attempts:
                pool.apply_async(_worker_run, ((submitted, episode_seed(seed, submitted), h, record),),
                                 callback=results.put, error_callback=results.put)
                submitted += 1
                in_flight += 1
            item = results.get()
            in_flight -= 1
            if isinstance(item, BaseException):
                raise RuntimeError(f"collect {task}: a worker failed: {item!r}") from item
            ready[item[0]] = item[1]
            while nxt in ready:
                yield nxt, ready.pop(nxt)
                nxt += 1
    finally:
        pool.terminate()
        pool.join()


def collect(task: str, n_episodes: int, out_path: str | Path, seed: int = 0, workers: int = 1,
            cameras: tuple[str, ...] = (), image_size: int = 84, horizon: int | None = None,
            valid_fraction: float = 0.1, progress: bool = True, variety: float = 1.0,
            extra_attrs: dict[str, Any] | None = None) -> Path:
    """Collect `n_episodes` successful demos of `task` with its scripted expert into `out_path`.

    Failed attempts are dropped and retried with the next episode seed (up to
    `2 * n_episodes + 10` attempts). The file is robomimic's layout (see
    `guides_pl.data.hdf5_writer`) with obs keys `robot0_*`, `object` and, for each camera,
    `<camera>_image` (image_size, image_size, 3) uint8 right side up; each demo also stores the
    expert's per-step phase (`expert_phase`) and its episode seed.

    Args:
        task: robosuite env name with a scripted expert (Lift, Stack, PickPlaceCan, Door,
            NutAssemblySquare).
        workers: processes collecting in parallel (1: in this process).
        horizon: step limit per attempt (default: the expert's own).
        variety: scale of per-episode style variation (0: nominal expert).
        progress: show a progress bar (demos written, success rate so far).
        extra_attrs: more `data` attributes (the collect cache's key, `guides_pl.envs.collect_cache`).

    Returns:
        `out_path`, which exists only once the whole collection succeeded.
    """
    from guides_pl.data.hdf5_writer import RobomimicWriter
    from guides_pl.data.tasks import task_description
    from guides_pl.envs.experts import EXPERTS
    from guides_pl.envs.factory import default_env_args

    if task not in EXPERTS:
        raise ValueError(f"no scripted expert for {task!r}; experts exist for {sorted(EXPERTS)}")
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    cameras = tuple(cameras)
    out_path = Path(out_path)
    max_attempts = 2 * n_episodes + 10
    env_args = default_env_args(task, cameras=cameras, image_size=image_size)
    expert_name = EXPERTS[task].__name__
    bar = _Progress(task, n_episodes, progress)
    attempts = 0
    with _sigterm_as_interrupt(), RobomimicWriter(
        out_path, env_args, task_description(task),
        attrs={schema.ATTR_COLLECTOR: f"scripted:{expert_name}", schema.ATTR_EXPERT_VARIETY: float(variety),
               **(extra_attrs or {})},
    ) as writer:
        try:
            stream = iter_attempts(task, seed, max_attempts, workers, cameras, image_size, horizon, variety)
            try:
                for attempts, (_, ep) in enumerate(stream, start=1):
                    if ep.success:
                        writer.add_demo(
                            ep.actions, ep.obs, ep.next_obs, ep.states, ep.rewards, ep.dones,
                            model_file=ep.model_file,
                            extra={schema.KEY_EXPERT_PHASE: np.array(ep.phases)},
                            attrs={schema.ATTR_EPISODE_SEED: ep.seed},
                        )
                    bar.update(len(writer.demos), len(writer.demos), attempts)
                    if len(writer.demos) == n_episodes:
                        break
            finally:
                stream.close()
        finally:
            bar.close()
        if len(writer.demos) < n_episodes:
            raise RuntimeError(
                f"collect {task}: only {len(writer.demos)} of {attempts} attempts succeeded, "
                f"{n_episodes} demos were requested; nothing was written to {out_path}"
            )
        return writer.close(valid_fraction=valid_fraction, split_seed=seed)
