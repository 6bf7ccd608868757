"""The episode scheduler on the local pool's real worker processes, running a toy episode (a few
draws from `random.Random(seed)`) instead of a robosuite one, so that every failure the scheduler
handles can be staged in seconds: a worker that dies mid-episode is replaced and its episode rerun
exactly once from its seed, an episode whose workers keep dying is recorded as failed after
`max_attempts` runs, a hung worker times out, workers that cannot start fail the run's episodes,
and an exception from `on_result` kills the workers and propagates. Nothing is counted twice.

The toy worker (tests/scheduler_toy_worker.py) is imported by name in the spawned workers
(tests/ is on their path: spawned processes inherit sys.path); it imports nothing heavy, so a
worker starts in a fraction of a second."""

from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path

import pytest
from scheduler_toy_worker import toy_episode, toy_main

from guides_pl.evaluation import results as R
from guides_pl.evaluation.results import EpisodeResult, WorkerEvent
from guides_pl.evaluation.rollout import ProcessPool, RolloutConfig
from guides_pl.evaluation.scheduler import run_scheduled


def _outcomes(episodes: list[EpisodeResult]) -> list[tuple]:
    return [(e.index, e.seed, e.success, e.length, e.episode_return) for e in episodes]


def _run(tmp_path: Path, config: RolloutConfig, n_workers: int, fail_episode: int = -1, how: str = "die",
         once: bool = True, on_result: Callable[[ProcessPool, EpisodeResult], None] | None = None,
         ) -> tuple[list[EpisodeResult], list[WorkerEvent], list[tuple], list[int]]:
    """The scheduler over `n_workers` toy processes: (results by index, worker events,
    dispatches (worker, pid, index), indices passed to on_result). `on_result(pool, result)` runs
    after each result is recorded."""
    pool = ProcessPool(toy_main, (str(tmp_path), fail_episode, how, once))
    events: list[WorkerEvent] = []
    started: list[tuple] = []
    seen: list[int] = []

    def record(res: EpisodeResult) -> None:
        seen.append(res.index)
        if on_result is not None:
            on_result(pool, res)

    indices = list(range(config.n_episodes))
    out = run_scheduled(pool, n_workers, config, indices, events, lambda *a: started.append(a), record)
    return sorted(out, key=lambda e: e.index), events, started, seen


def test_a_worker_dying_mid_episode_is_replaced_and_its_episode_rerun_once(tmp_path: Path) -> None:
    config = RolloutConfig(n_episodes=6, seed=10)
    episodes, events, started, seen = _run(tmp_path, config, n_workers=3, fail_episode=2)
    died_pid = int((tmp_path / "failed_2").read_text())

    (event,) = events
    assert (event.kind, event.episode, event.pid, event.exitcode) == ("crashed", 2, died_pid, 3)
    assert event.detail in ("pipe closed", "process exited")
    assert sorted(seen) == list(range(6))  # each episode reported once, the rerun one included
    assert [e.attempts for e in episodes] == [1, 1, 2, 1, 1, 1]
    assert _outcomes(episodes) == _outcomes([toy_episode(i, 10 + i, 0) for i in range(6)])
    # the rerun ran on the dead worker's fresh replacement or another worker, never the dead pid
    runs_of_2 = [(w, pid) for w, pid, i in started if i == 2]
    assert len(runs_of_2) == 2 and runs_of_2[0][1] == died_pid and runs_of_2[1][1] != died_pid
    assert sorted(i for _, _, i in started) == [0, 1, 2, 2, 3, 4, 5]
    assert {e.worker for e in episodes} <= {0, 1, 2}


def test_a_worker_that_died_idle_is_replaced_when_handed_an_episode(tmp_path: Path) -> None:
    # The worker of the first result is killed (and reaped) while it waits for its next episode:
    # handing it one fails on the closed pipe, which must count as a crash, not stop the run.
    # At the first result at most 2 of the 6 episodes were handed out, so its slot gets another.
    killed: list[tuple[int, int]] = []  # (worker, pid)

    def kill_after_first_result(pool: ProcessPool, res: EpisodeResult) -> None:
        if not killed:
            proc = pool.procs[res.worker]
            killed.append((res.worker, proc.pid))
            proc.kill()
            proc.join(timeout=10)
            assert proc.exitcode == -signal.SIGKILL  # gone before the scheduler dispatches again

    config = RolloutConfig(n_episodes=6, seed=20)
    episodes, events, started, seen = _run(tmp_path, config, n_workers=2, on_result=kill_after_first_result)

    ((wid, pid),) = killed
    (event,) = events
    lost = event.episode  # the episode handed to the dead worker
    assert (event.kind, event.worker, event.pid, event.exitcode) == ("crashed", wid, pid, -signal.SIGKILL)
    assert event.detail.startswith("pipe closed")
    runs_on_dead = [i for _, p, i in started if p == pid]
    assert len(runs_on_dead) == 2 and runs_on_dead[1] == lost  # its first episode, then the lost one
    assert sorted(seen) == list(range(6))  # each episode reported once
    assert [e.attempts for e in episodes] == [2 if i == lost else 1 for i in range(6)]
    assert _outcomes(episodes) == _outcomes([toy_episode(i, 20 + i, 0) for i in range(6)])
    assert sorted(i for _, _, i in started) == sorted([*range(6), lost])


def test_an_episode_whose_workers_keep_dying_fails_after_max_attempts(tmp_path: Path) -> None:
    config = RolloutConfig(n_episodes=3, seed=0, max_attempts=2)
    episodes, events, started, seen = _run(tmp_path, config, n_workers=2, fail_episode=1, once=False)

    assert [(e.kind, e.episode) for e in events] == [("crashed", 1)] * 2
    assert sorted(seen) == [0, 1, 2]
    failed = episodes[1]
    assert (failed.success, failed.attempts, failed.seed) == (False, 2, 1)
    assert failed.reason.startswith(f"{R.REASON_WORKER_CRASHED}: worker crashed 2 times (")
    assert _outcomes([episodes[0], episodes[2]]) == _outcomes([toy_episode(0, 0, 0), toy_episode(2, 2, 0)])
    assert sorted(i for _, _, i in started) == [0, 1, 1, 2]


def test_a_hung_worker_times_out_and_its_episode_is_rerun(tmp_path: Path) -> None:
    config = RolloutConfig(n_episodes=2, seed=5, episode_timeout_s=2.0)
    episodes, events, _, seen = _run(tmp_path, config, n_workers=1, fail_episode=0, how="hang")

    (event,) = events
    assert (event.kind, event.episode, event.detail) == ("timeout", 0, "no result after 2 s")
    assert event.pid == int((tmp_path / "failed_0").read_text()) and event.exitcode is not None
    assert [e.attempts for e in episodes] == [2, 1] and sorted(seen) == [0, 1]
    assert _outcomes(episodes) == _outcomes([toy_episode(0, 5, 0), toy_episode(1, 6, 0)])


def test_workers_that_cannot_start_fail_the_episodes(tmp_path: Path) -> None:
    config = RolloutConfig(n_episodes=3, seed=0, max_attempts=3)
    episodes, events, started, _ = _run(tmp_path, config, n_workers=1, how="no_start")

    assert [(e.kind, e.episode, e.exitcode) for e in events] == [("crashed", -1, 4)] * 3
    assert started == []
    assert [(e.index, e.seed, e.reason) for e in episodes] == [
        (i, i, f"{R.REASON_WORKER_CRASHED}: workers failed to start 3 times") for i in range(3)]


def test_an_exception_from_on_result_kills_the_workers_and_propagates(tmp_path: Path) -> None:
    class Stop(Exception):
        pass

    def stop(res: EpisodeResult) -> None:
        raise Stop(res.index)

    pids: list[int] = []
    pool = ProcessPool(toy_main, (str(tmp_path), -1, "die", True))
    with pytest.raises(Stop):
        run_scheduled(pool, 2, RolloutConfig(n_episodes=4), [0, 1, 2, 3], [],
                      lambda w, pid, i: pids.append(pid), stop)
    assert pids  # it ran, and stopped at the first result
    # killed, not asked to finish: a stopped toy worker would exit 0
    assert {p.exitcode for p in pool.procs.values()} == {-signal.SIGKILL}
