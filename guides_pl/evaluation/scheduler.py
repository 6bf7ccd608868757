"""The episode scheduler shared by the rollout backends: one loop over a small worker interface.

A `WorkerPool` is `n` worker slots that each run one episode at a time: the local pool's
subprocesses (`guides_pl.evaluation.rollout`) and Ray's actors (`guides_pl.evaluation.ray_backend`)
implement it. The scheduler owns everything else: which episode goes to which idle worker, the
startup and episode deadlines, replacing a worker that died or timed out and rerunning its episode
from its seed (up to `max_attempts` runs), giving up when workers cannot even start, and keeping
results by episode index, one each, so that nothing is counted twice.

A slot's life: `start(wid)` (the worker imports, builds its policy and env) -> a `Ready` event ->
`dispatch(wid, i, seed, video)` -> a `Finished` event with the episode's result -> the next
episode; a `Died` event at any point, or no event before the slot's deadline, gets the slot
`kill`ed and started again.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from guides_pl.evaluation import results as R
from guides_pl.evaluation.results import EpisodeResult, WorkerEvent

EpisodeStartHook = Callable[[int, int, int], None]  # (worker id, worker pid, episode index)


@dataclass(frozen=True)
class Ready:
    """The worker of slot `wid` built its policy and env and waits for episodes."""

    wid: int
    pid: int


@dataclass(frozen=True)
class Finished:
    """The worker of slot `wid` returned its episode's result (an `EpisodeResult` dict)."""

    wid: int
    result: dict[str, Any]


@dataclass(frozen=True)
class Died:
    """The worker of slot `wid` is gone (process exited, pipe closed, actor died): `detail` says how."""

    wid: int
    detail: str


Event = Ready | Finished | Died


class WorkerPool(Protocol):
    """Worker slots 0..n-1 of one backend; the scheduler calls these from one thread.

    Attributes:
        name: what a worker is called in messages ("worker", "ray worker").
        exit_codes: whether `kill` reports exit codes (processes do; Ray actors do not), shown
            in the replacement's stderr line.
    """

    name: str
    exit_codes: bool

    def start(self, wid: int) -> int:
        """Start a fresh worker in slot `wid` (replacing a killed one); its pid if known yet, else -1."""
        ...

    def dispatch(self, wid: int, index: int, seed: int, video: bool) -> None:
        """Hand episode `index` (seed `seed`, record a video or not) to the ready, idle worker `wid`.
        A worker found gone here (it died while idle) is not an error: the next `poll` reports it `Died`."""
        ...

    def poll(self, wids: Sequence[int], timeout: float) -> list[Event]:
        """Wait up to `timeout` s for news from the busy (starting or running) workers `wids`; at
        most one event per worker, in slot order; [] when the time ran out."""
        ...

    def kill(self, wid: int) -> int | None:
        """Kill the worker of slot `wid` at once (it may be gone already); its exit code if known."""
        ...

    def close(self, aborted: bool) -> None:
        """End every worker: asked to stop when the run finished, killed when it was `aborted`."""
        ...


class ScheduleSettings(Protocol):
    """What the scheduler reads of a `RolloutConfig`."""

    seed: int
    video_episodes: int
    startup_timeout_s: float
    max_attempts: int

    @property
    def timeout_s(self) -> float: ...


@dataclass
class _Slot:
    """Scheduler-side state of one worker slot."""

    pid: int
    deadline: float
    ready: bool = False
    episode: int | None = None

    @property
    def busy(self) -> bool:  # starting up or running an episode: something to wait for
        return not self.ready or self.episode is not None


def run_scheduled(
    pool: WorkerPool, n_workers: int, config: ScheduleSettings, indices: list[int], events: list[WorkerEvent],
    on_episode_start: EpisodeStartHook | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Run episodes `indices` (episode i with seed `config.seed + i`) on `n_workers` slots of `pool`.

    Args:
        pool: the backend's workers.
        n_workers: slots to use, at least 1.
        config: seeds, videos, timeouts, attempts.
        indices: the episodes to run, handed out in this order.
        events: each worker replacement is appended here.
        on_episode_start: called when an episode is handed to a worker: (worker id, pid, index).
        on_result: called once with each finished episode; an exception it raises stops the run
            (workers are killed) and propagates.

    Returns:
        One result per index, in the order they finished (unsorted).
    """
    pending: deque[int] = deque(indices)
    attempts: dict[int, int] = dict.fromkeys(indices, 0)
    done: dict[int, EpisodeResult] = {}
    startup_failures = 0

    def start(wid: int) -> _Slot:
        pid = pool.start(wid)
        return _Slot(pid=pid, deadline=time.monotonic() + config.startup_timeout_s)

    def replace(wid: int, kind: str, detail: str) -> None:
        nonlocal startup_failures
        s = slots[wid]
        exitcode = pool.kill(wid)
        i = s.episode
        events.append(WorkerEvent(worker=wid, pid=s.pid, episode=-1 if i is None else i, kind=kind,
                                  exitcode=exitcode, detail=detail))
        print(f"[rollout] {pool.name} {wid} (pid {s.pid}) {kind}" + (f" (exit code {exitcode})" if pool.exit_codes else "")
              + ("" if i is None else f" during episode {i}; rerunning it"), file=sys.stderr, flush=True)
        if i is None:
            startup_failures += 1
        elif attempts[i] >= config.max_attempts:
            reason = R.REASON_TIMEOUT if kind == "timeout" else R.REASON_WORKER_CRASHED
            done[i] = EpisodeResult(index=i, seed=config.seed + i, worker=wid, attempts=attempts[i],
                                    reason=f"{reason}: worker {kind} {attempts[i]} times ({detail})")
            if on_result is not None:
                on_result(done[i])
        else:
            pending.appendleft(i)
        slots[wid] = start(wid)

    def handle(event: Event) -> None:
        nonlocal startup_failures
        s = slots[event.wid]
        if isinstance(event, Died):
            replace(event.wid, "crashed", event.detail)
        elif isinstance(event, Ready):
            s.ready, s.pid = True, event.pid
            startup_failures = 0
        else:
            res = EpisodeResult.from_dict(event.result)
            res.attempts = attempts[res.index]
            s.episode = None
            if res.index not in done:  # a late result of an episode already settled is not counted again
                done[res.index] = res
                if on_result is not None:
                    on_result(res)

    slots: list[_Slot] = []
    aborted = True
    try:
        for w in range(n_workers):
            slots.append(start(w))
        while len(done) < len(indices):
            if startup_failures >= config.max_attempts * n_workers:  # workers cannot even start
                for i in list(pending):
                    done[i] = EpisodeResult(index=i, seed=config.seed + i,
                                            reason=f"{R.REASON_WORKER_CRASHED}: {pool.name}s failed to start {startup_failures} times")
                pending.clear()
                if len(done) >= len(indices):
                    break
            for wid, s in enumerate(slots):
                if s.ready and s.episode is None and pending:
                    i = pending.popleft()
                    attempts[i] += 1
                    s.episode = i
                    s.deadline = time.monotonic() + config.timeout_s
                    pool.dispatch(wid, i, config.seed + i, i < config.video_episodes)
                    if on_episode_start is not None:
                        on_episode_start(wid, s.pid, i)
            busy = [wid for wid, s in enumerate(slots) if s.busy]
            if not busy:
                continue
            timeout = max(0.0, min(slots[wid].deadline for wid in busy) - time.monotonic())
            news = {e.wid: e for e in pool.poll(busy, timeout)}
            for wid in busy:  # slot order: each worker's news, else its deadline
                if wid in news:
                    handle(news[wid])
                elif time.monotonic() > slots[wid].deadline:
                    s = slots[wid]
                    limit = config.timeout_s if s.ready else config.startup_timeout_s
                    replace(wid, "timeout", f"no result after {limit:.0f} s")
        aborted = False
    finally:
        pool.close(aborted)  # aborted (on_result raised, Ctrl-C): no episode is waited for
    return list(done.values())
