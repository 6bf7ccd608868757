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
so an episode is never counted twice. The driver's loop is the local pool's
(`guides_pl.evaluation.scheduler`); `RayPool` is its Ray half.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from guides_pl.evaluation.results import EpisodeResult, WorkerEvent
from guides_pl.evaluation.scheduler import Died, Event, Finished, Ready, run_scheduled
from guides_pl.evaluation.specs import PolicySpec
from guides_pl.evaluation.worker import EpisodeOptions, EpisodeRunner, configure_process

log = logging.getLogger(__name__)


class EpisodeActor:
    """The Ray actor's class: one worker of the pool (wrapped by `ray.remote` in `RayPool`)."""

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


class RayPool:
    """The Ray backend's `WorkerPool`: one actor of `actor_cls` (wrapped by `ray.remote`) per slot.

    Args:
        ray: the connected `ray` module.
        actor_cls: has `ready() -> pid` (build, then report) and `run(index, seed, video) ->
            EpisodeResult dict`; built as `actor_cls(wid, *args)` (`EpisodeActor`).
        args: the rest of its constructor's arguments.
    """

    name = "ray worker"
    exit_codes = False  # Ray does not say how an actor's process ended

    def __init__(self, ray: Any, actor_cls: type, args: tuple) -> None:
        from ray.exceptions import GetTimeoutError, RayError

        self.ray, self.args, self.errors = ray, args, (RayError, GetTimeoutError)
        self.remote = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(actor_cls)
        self.handles: dict[int, Any] = {}
        self.calls: dict[int, Any] = {}  # ObjectRef of the slot's `ready()` or episode, until it returns
        self.ready: dict[int, bool] = {}

    def start(self, wid: int) -> int:
        self.handles[wid] = handle = self.remote.remote(wid, *self.args)
        self.calls[wid], self.ready[wid] = handle.ready.remote(), False
        return -1  # the actor's pid comes with `ready()`

    def dispatch(self, wid: int, index: int, seed: int, video: bool) -> None:
        self.calls[wid] = self.handles[wid].run.remote(index, seed, video)

    def poll(self, wids: Sequence[int], timeout: float) -> list[Event]:
        busy = {self.calls[w]: w for w in wids if self.calls.get(w) is not None}
        if not busy:
            return []
        finished, _ = self.ray.wait(list(busy), num_returns=1, timeout=timeout)
        out: list[Event] = []
        for ref in finished:
            w = busy[ref]
            self.calls[w] = None
            try:
                value = self.ray.get(ref, timeout=60)
            except self.errors as err:  # the actor died (or its call could not run)
                out.append(Died(w, " ".join(str(err).split())[:300]))
                continue
            if self.ready[w]:
                out.append(Finished(w, value))
            else:
                self.ready[w] = True
                out.append(Ready(w, int(value)))
        return out

    def kill(self, wid: int) -> int | None:
        self.calls[wid] = None
        try:
            self.ray.kill(self.handles[wid], no_restart=True)
        except self.errors[0]:  # already gone
            pass
        return None

    def close(self, aborted: bool) -> None:
        for wid in sorted(self.handles):  # nothing to finish on an actor: killed either way
            self.kill(wid)


def run_in_ray(
    config: Any, spec: PolicySpec, env_args: dict[str, Any], indices: list[int], events: list[WorkerEvent],
    on_episode_start: Callable[[int, int, int], None] | None,
    on_result: Callable[[EpisodeResult], None] | None,
) -> list[EpisodeResult]:
    """Run `indices` of `config` (a `RolloutConfig`) on Ray actors; the episodes, unsorted.

    `config.n_workers` actors (<= 0: one per CPU of the cluster), at most one per episode."""
    ray = connect(getattr(config, "address", None))
    n_workers = config.n_workers if config.n_workers > 0 else int(ray.cluster_resources().get("CPU", 1))
    n_workers = max(1, min(n_workers, len(indices)))
    pool = RayPool(ray, EpisodeActor, (spec, env_args, config.episode_options(), config.gl_backend))
    return run_scheduled(pool, n_workers, config, indices, events, on_episode_start, on_result)
