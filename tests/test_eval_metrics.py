"""Success-rate statistics and reports: Wilson interval, the DDP-pooled metric, table/JSON/PNG."""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import socket

import pytest
import torch

from guides_pl.evaluation.metrics import SuccessRate, wilson_interval
from guides_pl.evaluation.report import format_table, plot_success, write_json
from guides_pl.evaluation.results import EpisodeResult, RolloutResult, WorkerEvent


def test_wilson_interval_known_values() -> None:
    # Reference values (statsmodels proportion_confint(method="wilson")).
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.23659, abs=1e-4), pytest.approx(0.76341, abs=1e-4))
    lo, hi = wilson_interval(50, 50)
    assert hi == 1.0 and lo == pytest.approx(0.92865, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(3, 2)


def test_success_rate_metric_counts() -> None:
    m = SuccessRate()
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert math.isnan(float(m.compute()))
    m.update(torch.tensor([True, False, True]))
    m.update([False])
    assert float(m.compute()) == pytest.approx(0.5)
    assert m.counts() == (2, 4)
    assert m.interval() == wilson_interval(2, 4)
    with pytest.raises(ValueError, match="0/1"):
        m.update(torch.tensor([0.5]))


def _ddp_worker(rank: int, port: int, successes: list[list[bool]], out: mp.Queue) -> None:
    import torch.distributed as dist

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=len(successes))
    m = SuccessRate()
    m.update(torch.tensor(successes[rank]))
    rate = float(m.compute())
    counts = m.counts()
    out.put((rank, rate, counts, int(m.total)))  # local state is restored after syncing
    dist.destroy_process_group()


def test_success_rate_sync_sums_states() -> None:
    # torchmetrics' own sync path with a gather that returns a second rank's state (3 episodes,
    # 1 success here; 1 episode, 1 success there).
    m = SuccessRate()
    m.update(torch.tensor([True, False, False]))
    other = {"successes": torch.tensor(1), "total": torch.tensor(1)}
    states = iter([other["successes"], other["total"]])

    def gather(t: torch.Tensor, group=None) -> list[torch.Tensor]:
        return [t, next(states)]

    m.sync(dist_sync_fn=gather, distributed_available=lambda: True)
    assert (int(m.successes), int(m.total)) == (2, 4)
    m.unsync()
    assert (int(m.successes), int(m.total)) == (1, 3)


@pytest.mark.slow
def test_success_rate_pools_episodes_across_ddp_ranks() -> None:
    # Rank 0 ran 3 episodes (1 success), rank 1 ran 1 (1 success): the pooled rate is 2/4, not
    # the mean of the per-rank rates (2/3).
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    episodes = [[True, False, False], [True]]
    procs = [ctx.Process(target=_ddp_worker, args=(r, port, episodes, out)) for r in range(2)]
    for p in procs:
        p.start()
    got = sorted(out.get(timeout=120) for _ in procs)
    for p in procs:
        p.join(timeout=30)
    assert [g[1] for g in got] == [pytest.approx(0.5)] * 2
    assert [g[2] for g in got] == [(2, 4)] * 2
    assert [g[3] for g in got] == [3, 1]


def _result(task: str, outcomes: list[tuple[bool, int, float]], wall: float = 10.0) -> RolloutResult:
    eps = [EpisodeResult(index=i, seed=i, success=s, length=n, episode_return=r, reason="success" if s else "horizon",
                         time_env_s=0.01 * n, time_policy_s=0.002 * n)
           for i, (s, n, r) in enumerate(outcomes)]
    return RolloutResult(task=task, env_name=task, episodes=eps, horizon=100, seed=0, n_workers=2, wall_time_s=wall)


def test_table_json_and_chart(tmp_path) -> None:
    a = _result("Lift", [(True, 50, 1.0), (False, 100, 0.0), (True, 70, 1.0)])
    b = _result("Can", [(False, 100, 0.0)] * 2, wall=3.0)
    b.episodes[1].reason = "nan_action: non-finite action at step 3"
    b.worker_events.append(WorkerEvent(worker=1, pid=123, episode=0, kind="crashed", exitcode=-9))
    table = format_table([a, b])
    lines = table.splitlines()
    assert lines[0].split()[:3] == ["task", "episodes", "success"]
    assert "Lift" in lines[2] and "66.7%" in lines[2] and "[ 20.8,  93.9]" in lines[2] and "73.3" in lines[2]
    assert "Can" in lines[3] and "0.0%" in lines[3] and lines[3].split()[-1] == "1"  # one error episode
    # Timings vary between runs; the table must not show them.
    c = _result("Lift", [(True, 50, 1.0), (False, 100, 0.0), (True, 70, 1.0)], wall=99.0)
    assert format_table([c]) == format_table([a])

    path = write_json([a, b], tmp_path / "out" / "result.json", extra={"argv": ["x"]})
    doc = json.loads(path.read_text())
    assert doc["argv"] == ["x"]
    s = doc["runs"][1]["summary"]
    assert s["episodes"] == 2 and s["errors"] == 1 and s["reasons"] == {"horizon": 1, "nan_action": 1}
    assert s["worker_restarts"] == 1 and doc["runs"][1]["worker_events"][0]["exitcode"] == -9
    assert doc["runs"][0]["summary"]["time_per_step_ms"]["env"] == pytest.approx(10.0)
    assert len(doc["runs"][0]["episodes"]) == 3
    assert not list(tmp_path.glob("out/.*"))  # no temp files left behind

    png = plot_success([a, b], tmp_path / "out" / "success.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def test_recording_rollout_results_does_not_import_torchmetrics() -> None:
    # A rollout worker imports the results module in every process it starts; torchmetrics
    # (and through it transformers and torchvision) added ~8 s to each worker's start.
    import subprocess
    import sys

    code = ("import sys, guides_pl.evaluation.worker, guides_pl.experiments.experiment_report; "
            "print('torchmetrics' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
