"""Ray as a rollout backend (`RolloutConfig.backend = "ray"`; the `guides-pl[ray]` extra).

The same episodes as the local pool (`guides_pl.evaluation.rollout`), on the cores of a Ray
cluster: each worker is a Ray actor (one CPU) holding one `EpisodeRunner`, so it builds its
policy and env once and then runs the episodes the driver hands it, one `run(index, seed, video)`
call each. Episode i still uses seed `seed + i` and is reseeded from it alone, so the table is
identical, episode for episode, to the local pool's whatever the actor count or placement.

Inputs travel by path, not through the object store: the actor gets the `PolicySpec` (a
checkpoint path and options that name the Instructor folder, the datasets, a Reflector store)
and opens those files itself, and writes videos to `video_dir`. On one machine that is nothing to
arrange; on a cluster every node needs the same paths (a shared file system) and guides-pl
installed. A node that lacks a file fails its episode with the `policy_error` / `env_error` the
local pool gives, and the run stops on it as a configuration error.

Failures: an actor that dies (its process killed, OOM, a segfault; Ray raises `RayActorError`)
or stays busy past the episode timeout is killed and replaced by a fresh actor, and its episode
is queued again, to run from its seed on the new actor, up to `max_attempts` runs. Ray's own task
retries are off (`max_restarts=0`, `max_task_retries=0`): the driver does the retrying, so it
records each replacement as a `WorkerEvent`, and results are kept by episode index, one each,
so an episode is never counted twice.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from guides_pl.evaluation import results as R
from guides_pl.evaluation.results import EpisodeResult, WorkerEvent
from guides_pl.evaluation.specs import PolicySpec
from guides_pl.evaluation.worker import EpisodeOptions, EpisodeRunner, configure_process

log = logging.getLogger(__name__)


class EpisodeActor:
    """The Ray actor's class: one worker of the pool (wrapped by `ray.remote` in `run_in_ray`)."""

    def __init__(self, wid: int, spec: PolicySpec, env_args: dict[str, Any], options: EpisodeOptions,
                 mujoco_gl: str) -> None:
        os.dup2(2, 1)  # library chatter to stderr: Ray forwards a worker's stdout to the driver's
        sys.stdout = sys.stderr
        configure_process(mujoco_gl)
        self.runner = EpisodeRunner(spec, env_args, options, worker=wid)

    def ready(self) -> int:
        """Build policy and env (errors are kept for the first episode to report); the pid."""
        self.runner.prepare()
        return os.getpid()

    def run(self, index: int, seed: int, video: bool) -> dict[str, Any]:
        return self.runner.run(index, seed, video).to_dict()


def connect(address: str | None) -> Any:
    """The `ray` module, connected: an instance already initialised in this process (a test's
    `ray.init(num_cpus=2)`) is used as it is; else `ray.init(address)` (None: a local instance,
    or the cluster $RAY_ADDRESS names; "auto": the one `ray start` runs on this node)."""
    from guides_pl.extras import require

    ray = require("ray")
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=True)
    elif address is not None:
        log.info("ray is already initialised in this process; --address %s is not used", address)
    return ray


@dataclass
class _Actor:
    """Driver-side handle of one actor."""

    wid: int
    handle: Any
    pending: Any  # ObjectRef of `ready()` until it returns, then of the episode being run
    deadline: float
    pid: int = -1
    ready: bool = False
    episode: int | None = None


def run_in_ray(
    config: Any, spec: PolicySpec, env_args: dict[str, Any], indices: list[int], events: list[WorkerEvent],
    on_episode_start: Callable[[int, int, int], None] | None,
    on_result: Callable[[EpisodeResult], None] | None,
) -> list[EpisodeResult]:
    """Run `indices` of `config` (a `RolloutConfig`) on Ray actors; the episodes, unsorted.

    `config.n_workers` actors (<= 0: one per CPU of the cluster), at most one per episode."""
    ray = connect(getattr(config, "address", None))
    from ray.exceptions import GetTimeoutError, RayError

    n_workers = config.n_workers if config.n_workers > 0 else int(ray.cluster_resources().get("CPU", 1))
    n_workers = max(1, min(n_workers, len(indices)))
    remote = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(EpisodeActor)
    args = (spec, env_args, config.episode_options(), config.gl_backend)
    pending: deque[int] = deque(indices)
    attempts: dict[int, int] = dict.fromkeys(indices, 0)
    done: dict[int, EpisodeResult] = {}
    startup_failures = 0

    def start(wid: int) -> _Actor:
        handle = remote.remote(wid, *args)
        return _Actor(wid, handle, handle.ready.remote(), time.monotonic() + config.startup_timeout_s)

    actors = [start(w) for w in range(n_workers)]

    def replace(a: _Actor, kind: str, detail: str) -> None:
        nonlocal startup_failures
        try:
            ray.kill(a.handle, no_restart=True)
        except RayError:  # already gone
            pass
        i = a.episode
        events.append(WorkerEvent(worker=a.wid, pid=a.pid, episode=-1 if i is None else i, kind=kind,
                                  exitcode=None, detail=detail))
        print(f"[rollout] ray worker {a.wid} (pid {a.pid}) {kind}"
              + ("" if i is None else f" during episode {i}; rerunning it"), file=sys.stderr, flush=True)
        if i is None:
            startup_failures += 1
        elif attempts[i] >= config.max_attempts:
            reason = R.REASON_TIMEOUT if kind == "timeout" else R.REASON_WORKER_CRASHED
            done[i] = EpisodeResult(index=i, seed=config.seed + i, worker=a.wid, attempts=attempts[i],
                                    reason=f"{reason}: worker {kind} {attempts[i]} times ({detail})")
            if on_result is not None:
                on_result(done[i])
        else:
            pending.appendleft(i)
        actors[a.wid] = start(a.wid)

    try:
        while len(done) < len(indices):
            if startup_failures >= config.max_attempts * n_workers:  # actors cannot even start
                for i in list(pending):
                    done[i] = EpisodeResult(index=i, seed=config.seed + i,
                                            reason=f"{R.REASON_WORKER_CRASHED}: ray workers failed to start {startup_failures} times")
                pending.clear()
                if len(done) >= len(indices):
                    break
            for a in actors:
                if a.ready and a.episode is None and pending:
                    i = pending.popleft()
                    attempts[i] += 1
                    a.episode = i
                    a.deadline = time.monotonic() + config.timeout_s
                    a.pending = a.handle.run.remote(i, config.seed + i, i < config.video_episodes)
                    if on_episode_start is not None:
                        on_episode_start(a.wid, a.pid, i)
            busy = {a.pending: a for a in actors if a.pending is not None}
            if not busy:
                continue
            timeout = max(0.0, min(a.deadline for a in busy.values()) - time.monotonic())
            finished, _ = ray.wait(list(busy), num_returns=1, timeout=timeout)
            for ref in finished:
                a = busy[ref]
                a.pending = None
                try:
                    value = ray.get(ref, timeout=60)
                except (RayError, GetTimeoutError) as err:  # the actor died (or its call could not run)
                    replace(a, "crashed", " ".join(str(err).split())[:300])
                    continue
                if not a.ready:
                    a.ready, a.pid = True, int(value)
                    startup_failures = 0
                    continue
                res = EpisodeResult.from_dict(value)
                res.attempts = attempts[res.index]
                if res.index not in done:
                    done[res.index] = res
                    if on_result is not None:
                        on_result(res)
                a.episode = None
            now = time.monotonic()
            for a in list(actors):
                if a.pending is not None and now > a.deadline:
                    limit = config.timeout_s if a.ready else config.startup_timeout_s
                    a.pending = None
                    replace(a, "timeout", f"no result after {limit:.0f} s")
    finally:
        for a in actors:
            try:
                ray.kill(a.handle, no_restart=True)
            except RayError:  # already gone
                pass
    return list(done.values())
