"""The rollout runner: N seeded episodes of one policy, spread over worker subprocesses.

Episode i always uses seed `seed + i` and is reseeded from it alone (see `worker.py`), so a run's
per-episode results do not depend on the number of workers or on which worker ran what.

Workers are `spawn`ed processes (fresh interpreter: no forked MuJoCo/EGL or torch state), each
with its own env and renderer (`ProcessPool`). The parent schedules (`guides_pl.evaluation.scheduler`,
the loop the Ray backend shares): it sends each idle worker the next episode index over the
worker's own pipe and waits on all pipes and process sentinels at once. A worker
that dies (segfault, OOM kill, SIGKILL) or runs past the episode timeout is killed, replaced by a
fresh process, and its episode is rerun; the replacement is recorded in
`RolloutResult.worker_events`. An episode whose worker dies `max_attempts` times is recorded as a
failure and the run goes on. An episode whose policy or env cannot be built (`config_error`) stops
the run with `RolloutConfigError` unless `stop_on_config_error` is off. Per-worker pipes rather than one shared queue: a process killed
while holding a shared queue's lock would deadlock every other worker.

`RolloutConfig.backend = "ray"` runs the same episodes on Ray actors instead
(`guides_pl.evaluation.ray_backend`, the `guides-pl[ray]` extra): same seeds, same results.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from multiprocessing.connection import wait
from typing import Any, Literal

from guides_pl.evaluation import results as R
from guides_pl.evaluation.results import EpisodeResult, RolloutConfigError, RolloutResult, WorkerEvent
from guides_pl.evaluation.scheduler import Died, EpisodeStartHook, Event, Finished, Ready, run_scheduled
from guides_pl.evaluation.specs import PolicySpec
from guides_pl.evaluation.worker import EpisodeOptions, EpisodeRunner, configure_process, worker_main

log = logging.getLogger(__name__)


@dataclass
class RolloutConfig:
    """Settings of a rollout run.

    Attributes:
        n_episodes: N; episode i uses seed `seed + i`.
        horizon: H, the step limit of an episode.
        n_workers: worker subprocesses; 0 runs episodes in this process (no restarts).
        video_episodes: record the first this many episodes (by index) as mp4 into `video_dir`.
        episode_timeout_s: a worker busy longer than this on one episode is killed and replaced
            (None: 120 s + 1 s per step of horizon).
        startup_timeout_s: limit for a worker to import, build its policy and env.
        max_attempts: runs of one episode before it is recorded as failed by its worker dying.
        mujoco_gl: headless GL backend of the workers ("egl" or "osmesa"; None: $MUJOCO_GL or egl).
        episode_indices: run only these episode indices (seeds still `seed + i`); None: all N.
        stop_on_config_error: raise `RolloutConfigError` at the first episode whose policy or env
            cannot be built (and for missing env metadata) instead of recording every episode as
            failed.
        backend: "local" (this module's worker subprocesses) or "ray" (Ray actors,
            `guides_pl.evaluation.ray_backend`; `n_workers` actors, 0: one per cluster CPU).
        address: the Ray cluster to connect to (None: a local instance, or $RAY_ADDRESS).
    """

    n_episodes: int = 50
    horizon: int = 400
    seed: int = 0
    n_workers: int = 1
    terminate_on_success: bool = True
    video_episodes: int = 0
    video_dir: str | None = None
    video_camera: str = "agentview"
    video_size: int = 128
    video_fps: int = 20
    episode_timeout_s: float | None = None
    startup_timeout_s: float = 300.0
    max_attempts: int = 3
    mujoco_gl: str | None = None
    episode_indices: Sequence[int] | None = field(default=None)
    stop_on_config_error: bool = True
    backend: Literal["local", "ray"] = "local"
    address: str | None = None

    def episode_options(self) -> EpisodeOptions:
        names = {f.name for f in fields(EpisodeOptions)}
        return EpisodeOptions(**{k: getattr(self, k) for k in names})

    @property
    def timeout_s(self) -> float:
        return self.episode_timeout_s if self.episode_timeout_s is not None else 120.0 + 1.0 * self.horizon

    @property
    def gl_backend(self) -> str:
        return self.mujoco_gl or os.environ.get("MUJOCO_GL") or "egl"


class ProcessPool:
    """The local backend's `WorkerPool`: one `spawn`ed subprocess per slot, each with its own pipe.

    Args:
        target: the subprocess main, called as `target(wid, conn, *args)`; it sends ("ready", pid)
            once built, then ("result", EpisodeResult dict) for each (index, seed, video) received,
            and returns on `None` (`worker.worker_main`).
        args: the rest of `target`'s arguments (picklable).
    """

    name = "worker"
    exit_codes = True

    def __init__(self, target: Callable[..., None], args: tuple) -> None:
        self.ctx = mp.get_context("spawn")
        self.target, self.args = target, args
        self.procs: dict[int, Any] = {}
        self.conns: dict[int, Any] = {}
        self.lost: dict[int, str] = {}  # slot -> how handing it an episode failed (reported by `poll`)

    def start(self, wid: int) -> int:
        self.lost.pop(wid, None)
        conn, child = self.ctx.Pipe(duplex=True)
        proc = self.ctx.Process(target=self.target, args=(wid, child, *self.args), daemon=True,
                                name=f"guides-pl-rollout-{wid}")
        proc.start()
        child.close()  # the child's end lives in the child only: EOF here when it dies
        self.procs[wid], self.conns[wid] = proc, conn
        return proc.pid or -1

    def dispatch(self, wid: int, index: int, seed: int, video: bool) -> None:
        # A worker that died while idle is noticed only here (idle slots are not polled): the
        # send fails on the closed pipe. Reported as a death at the next `poll`, as Ray reports an
        # episode handed to a dead actor, so the scheduler replaces it and reruns the episode.
        try:
            self.conns[wid].send((index, seed, video))
        except (BrokenPipeError, EOFError, OSError) as err:
            self.lost[wid] = f"pipe closed on dispatch ({type(err).__name__})"

    def poll(self, wids: Sequence[int], timeout: float) -> list[Event]:
        if any(w in self.lost for w in wids):
            timeout = 0.0  # news already: do not wait on the others
        ready = set(wait([self.conns[w] for w in wids] + [self.procs[w].sentinel for w in wids], timeout=timeout))
        out: list[Event] = []
        for w in wids:
            conn, proc = self.conns[w], self.procs[w]
            if w in self.lost:
                out.append(Died(w, self.lost[w]))
            elif conn in ready:
                try:
                    kind, payload = conn.recv()
                except (EOFError, OSError):
                    out.append(Died(w, "pipe closed"))
                    continue
                if kind == "ready":
                    out.append(Ready(w, proc.pid or -1))
                elif kind == "result":
                    out.append(Finished(w, payload))
            elif proc.sentinel in ready or not proc.is_alive():
                out.append(Died(w, "process exited"))
        return out

    def kill(self, wid: int) -> int | None:
        proc = self.procs[wid]
        if proc.is_alive():
            proc.kill()
        proc.join(timeout=10)
        self.conns[wid].close()
        return proc.exitcode

    def close(self, aborted: bool) -> None:
        for wid in sorted(self.procs):
            self.kill(wid) if aborted else self._stop(wid)

    def _stop(self, wid: int) -> None:
        proc, conn = self.procs[wid], self.conns[wid]
        try:
            conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        proc.join(timeout=10)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=5)
        conn.close()


def _failed_run(indices: list[int], seed: int, reason: str) -> list[EpisodeResult]:
    return [EpisodeResult(index=i, seed=seed + i, reason=reason) for i in indices]


def run_rollouts(
    spec: PolicySpec,
    env_args: dict[str, Any] | None,
    config: RolloutConfig,
    task: str | None = None,
    on_episode_start: EpisodeStartHook | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
) -> RolloutResult:
    """Run the episodes of `config` for the policy `spec` in the env `env_args`.

    Args:
        spec: how each worker rebuilds the rollout policy.
        env_args: robomimic env_args; None (no env metadata) raises `RolloutConfigError`, or with
            `stop_on_config_error` off fails every episode with reason "no_env_metadata" without
            starting workers.
        config: episodes, horizon, seeds, workers, videos, timeouts.
        task: row name in reports (default: the env name).
        on_episode_start: called in this process when an episode is handed to a worker, with
            (worker id, worker pid, episode index); tests use it to kill workers.
        on_result: called with each finished episode (progress reporting); an exception it raises
            stops the run (workers are killed) and propagates.

    Returns:
        RolloutResult with episodes sorted by index.
    """
    indices = list(config.episode_indices) if config.episode_indices is not None else list(range(config.n_episodes))
    env_name = str((env_args or {}).get("env_name", "unknown"))
    start = time.perf_counter()
    events: list[WorkerEvent] = []
    finished: list[int] = []
    if config.backend not in ("local", "ray"):
        raise ValueError(f"RolloutConfig.backend {config.backend!r}: use 'local' or 'ray'")
    if env_args is None and config.stop_on_config_error:
        raise RolloutConfigError(f"{task or 'rollout'}: no env metadata to build the environment from")

    def checked(res: EpisodeResult) -> None:
        # a plain line per episode for commands that log at INFO (`experiment`); `evaluate` prints its own
        log.info("%s: episode %d/%d (seed %d): %s (%s) in %d steps", task or env_name, len(finished) + 1,
                 len(indices), res.seed, "success" if res.success else "failure", res.reason, res.length)
        finished.append(res.index)
        if config.stop_on_config_error and res.config_error:
            raise RolloutConfigError(f"{task or env_name}: episode {res.index} (seed {res.seed}) could not run: "
                                     f"{res.reason}; stopped before the next episode")
        if on_result is not None:
            on_result(res)

    if env_args is None:
        episodes = _failed_run(indices, config.seed, R.REASON_NO_ENV_METADATA)
    elif not indices:
        episodes = []
    elif config.backend == "ray":
        from guides_pl.evaluation.ray_backend import run_in_ray

        episodes = run_in_ray(config, spec, env_args, indices, events, on_episode_start, checked)
    elif config.n_workers <= 0:
        episodes = _run_in_process(spec, env_args, config, indices, checked)
    else:
        episodes = _run_in_workers(spec, env_args, config, indices, events, on_episode_start, checked)
    return RolloutResult(
        task=task or env_name, env_name=env_name, episodes=sorted(episodes, key=lambda e: e.index),
        horizon=config.horizon, seed=config.seed, n_workers=config.n_workers,
        wall_time_s=time.perf_counter() - start, worker_events=events, policy=spec.to_dict(),
    )


def _run_in_process(spec: PolicySpec, env_args: dict[str, Any], config: RolloutConfig, indices: list[int],
                    on_result: Callable[[EpisodeResult], None] | None) -> list[EpisodeResult]:
    os.environ.setdefault("MUJOCO_GL", config.gl_backend)
    configure_process(os.environ["MUJOCO_GL"])
    runner = EpisodeRunner(spec, env_args, config.episode_options(), worker=0)
    out = []
    try:
        for i in indices:
            res = runner.run(i, config.seed + i, i < config.video_episodes)
            out.append(res)
            if on_result is not None:
                on_result(res)
    finally:
        runner.close()
    return out


def _run_in_workers(
    spec: PolicySpec, env_args: dict[str, Any], config: RolloutConfig, indices: list[int],
    events: list[WorkerEvent], on_episode_start: EpisodeStartHook | None,
    on_result: Callable[[EpisodeResult], None] | None,
) -> list[EpisodeResult]:
    pool = ProcessPool(worker_main, (spec, env_args, config.episode_options(), config.gl_backend))
    return run_scheduled(pool, min(config.n_workers, len(indices)), config, indices, events, on_episode_start, on_result)
