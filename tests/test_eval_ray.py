"""Ray as a rollout backend: on a local Ray instance started here (`ray.init(num_cpus=2)`),
`guides-pl evaluate --backend ray` gives the local pool's table and episodes, and a Ray worker
that dies mid-episode is replaced, its episode rerun from its seed and counted once.

Slow: a Ray instance takes ~20 s to start on 2 busy cores, and each actor imports torch and
robosuite. Skipped when ray is not installed (`pip install 'guides-pl[ray]'`)."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest
from ray_local import local_ray

from guides_pl.evaluation.report import format_table
from guides_pl.evaluation.results import EpisodeResult, RolloutResult
from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
from guides_pl.evaluation.specs import PolicySpec, env_args_from_checkpoint

ray = pytest.importorskip("ray", reason="ray is not installed (the guides-pl[ray] extra): Ray backend untested")
pytestmark = pytest.mark.slow

TESTS = Path(__file__).resolve().parent
EPISODES = dict(n_episodes=4, horizon=30, seed=7)


def _outcomes(episodes: list[EpisodeResult]) -> list[tuple]:
    return [(e.index, e.seed, e.success, e.length, e.reason, e.episode_return) for e in episodes]


def _shaped(ckpt: Path) -> dict:
    # dense reward: equal returns mean equal trajectories
    env_args = env_args_from_checkpoint(ckpt)
    return {**env_args, "env_kwargs": {**env_args["env_kwargs"], "reward_shaping": True}}


@pytest.fixture(scope="module")
def ray_instance():
    # tests/ on the actors' path: the dying policy below is imported there by name
    yield from local_ray(ray, runtime_env={"env_vars": {"PYTHONPATH": str(TESTS)}})


def _evaluate(ckpt: Path, out: Path, *backend: str) -> tuple[dict, str]:
    """`guides-pl evaluate` of 4 short episodes on 2 workers: (result.json's one run, the table)."""
    from guides_pl.evaluation import evaluate_cli

    argv = ["--ckpt", str(ckpt), "--env-args", json.dumps(_shaped(ckpt)), "--episodes", str(EPISODES["n_episodes"]),
            "--horizon", str(EPISODES["horizon"]), "--seed", str(EPISODES["seed"]), "--workers", "2", "--quiet",
            "--out", str(out), *backend]
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert evaluate_cli.main(argv) == 0
    (run,) = json.loads((out / "result.json").read_text())["runs"]
    return run, stdout.getvalue()


def _episodes(run: dict) -> list[EpisodeResult]:
    return [EpisodeResult.from_dict(e) for e in run["episodes"]]


@pytest.fixture(scope="module")
def pool_run(tiny_base_ckpt: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, str]:
    """The reference: the local pool's `evaluate` (2 worker processes)."""
    return _evaluate(tiny_base_ckpt, tmp_path_factory.mktemp("pool"))


def test_evaluate_on_ray_equals_the_local_pool_episode_for_episode(ray_instance, pool_run, tiny_base_ckpt: Path,
                                                                    tmp_path: Path) -> None:
    pool, pool_table = pool_run
    on_ray, ray_table = _evaluate(tiny_base_ckpt, tmp_path, "--backend", "ray")
    assert _outcomes(_episodes(on_ray)) == _outcomes(_episodes(pool))
    assert len({e.episode_return for e in _episodes(pool)}) == 4  # the seeds give 4 different episodes
    assert ray_table == pool_table and "Lift" in ray_table
    assert on_ray["worker_events"] == [] and {e.attempts for e in _episodes(on_ray)} == {1}


def test_a_ray_worker_killed_mid_episode_is_replaced_and_its_episode_counted_once(
        ray_instance, pool_run, tiny_base_ckpt: Path, tmp_path: Path) -> None:
    pool, pool_table = pool_run
    marker = tmp_path / "died"
    spec = PolicySpec("dying_policy:from_checkpoint", str(tiny_base_ckpt),
                      {"marker": str(marker), "episode": 1, "step": 10})
    seen: list[int] = []
    result = run_rollouts(spec, _shaped(tiny_base_ckpt), RolloutConfig(n_workers=2, backend="ray", **EPISODES),
                          on_result=lambda e: seen.append(e.index))
    died_pid = int(marker.read_text())  # the worker really ran episode 1 up to step 10 and exited
    (event,) = result.worker_events
    assert (event.kind, event.episode, event.pid) == ("crashed", 1, died_pid)
    assert sorted(seen) == [0, 1, 2, 3]  # each episode reported once, the rerun one included
    assert [e.index for e in result.episodes] == [0, 1, 2, 3]
    assert [e.attempts for e in result.episodes] == [1, 2, 1, 1]
    assert _outcomes(result.episodes) == _outcomes(_episodes(pool))
    assert format_table([result]) + "\n" == pool_table
    assert isinstance(result, RolloutResult) and result.summary()["errors"] == 0
