"""`guides-pl experiment` on Ray: a small real experiment (a base arm, a control fine-tune of a
tiny base on 4 collected demos, an arm that rolls out the control's checkpoint; 1 training seed,
4 short episodes) gives the local runner's table, episode for episode, whether Ray runs its
rollouts (`--backend ray`) or its arms as tasks side by side (`--parallel-arms`), under the same
cache keys, so a Ray run reuses the local run's cached arms.

Slow: the Ray instance (started here, `ray.init(num_cpus=2)`) takes ~20 s to start on 2 busy
cores and each of its workers imports torch and robosuite. Skipped without ray (`guides-pl[ray]`)."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
from pathlib import Path

import pytest
import yaml
from payloads import control_experiment
from ray_local import local_ray

from guides_pl.experiments import experiment_cli

#: what decides an episode (timings and the worker that ran it do not)
OUTCOME = ("index", "seed", "success", "episode_return", "length", "reason", "guidance", "steps", "attempts")
#: the report row's fields that are timings of this run, not results
TIMINGS = ("cost", "train_time_s")


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray", reason="ray is not installed (the guides-pl[ray] extra): Ray arms untested")
    yield from local_ray(ray)


@pytest.fixture(scope="module")
def config(tiny_guides_ckpt: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    from guides_pl.policies.checkpoint_io import METADATA_KEY

    guides_ckpt, labeled = tiny_guides_ckpt
    root = tmp_path_factory.mktemp("ray_exp")
    # the tiny base with Lift's dense reward: equal returns then mean equal trajectories (with
    # the sparse one every failed episode returns 0, whatever it did)
    ckpt = torch.load(guides_ckpt.parent / "base.ckpt", weights_only=True)
    env_args = ckpt[METADATA_KEY]["env_args"]
    env_args = json.loads(env_args) if isinstance(env_args, str) else env_args
    env_args["env_kwargs"] = {**env_args["env_kwargs"], "reward_shaping": True}
    ckpt[METADATA_KEY]["env_args"] = env_args
    torch.save(ckpt, root / "base.ckpt")
    spec = control_experiment("small", root / "base.ckpt", labeled, root / "unused")
    spec["rollout"] = {"n_episodes": 4, "horizon": 12, "seed": 100, "n_workers": 0}
    spec["rollout_policy"] = {"gate": "phi"}  # no camera rendered for a CLIP gate
    spec["arms"] = [{"name": "base", "kind": "base"}, *spec["arms"],
                    {"name": "control_again", "guidance": "none", "train_from": "control"}]
    path = root / "small.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def _run(config: Path, out: Path, *flags: str) -> dict:
    """`guides-pl experiment` into `out`; its results.json."""
    with contextlib.redirect_stdout(io.StringIO()):
        assert experiment_cli.main(["--config", str(config), "--output-dir", str(out), *flags]) == 0
    return json.loads((out / "small" / "results.json").read_text())


@pytest.fixture(scope="module")
def local_run(config: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """The reference: the local runner, episodes in this process."""
    out = tmp_path_factory.mktemp("local")
    return out, _run(config, out)


def _episodes(out: Path) -> dict[str, list[dict]]:
    """Every arm's episodes as `rollouts.json` holds them (outcome fields only), by arm folder."""
    found = sorted((out / "small").rglob("rollouts.json"))
    return {str(p.parent.relative_to(out)): [{k: e[k] for k in OUTCOME} for e in json.loads(p.read_text())["episodes"]]
            for p in found}


def _keys(out: Path) -> dict[str, str]:
    """Each cached stage's cache key (`inputs_digest`), by file."""
    return {str(p.relative_to(out)): json.loads(p.read_text())["inputs_digest"]
            for name in ("train.json", "rollouts.json") for p in sorted((out / "small").rglob(name))}


def _table(report: dict) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in TIMINGS} for row in report["rows"]]


def _checkpoints(out: Path) -> dict[str, str]:
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((out / "small").rglob("final.ckpt"))}


def _assert_same_experiment(out: Path, report: dict, local: Path, local_report: dict) -> None:
    episodes = _episodes(local)
    assert set(episodes) == {"small/base", "small/control/seed_0", "small/control_again/seed_0"}
    assert all(len(eps) == 4 for eps in episodes.values())
    assert len({e["episode_return"] for e in episodes["small/base"]}) > 1  # the seeds give different episodes
    assert _episodes(out) == episodes
    assert _keys(out) == _keys(local) and len(_keys(local)) == 4  # one fine-tune, three arms' rollouts
    assert _checkpoints(out) == _checkpoints(local)  # the fine-tune too, bit for bit (1 thread each)
    assert _table(report) == _table(local_report)
    rows = {r["arm"]: r for r in report["rows"]}
    assert [r["episodes"] for r in report["rows"]] == [4, 4, 4] and rows["control"]["seeds"] == [0]
    assert rows["control_again"]["outcomes"] == rows["control"]["outcomes"]  # the same checkpoint and seeds


@pytest.mark.slow
def test_arms_as_parallel_ray_tasks_give_the_local_table(ray_instance, config: Path, local_run, tmp_path: Path,
                                                         caplog: pytest.LogCaptureFixture) -> None:
    local, local_report = local_run
    with caplog.at_level(logging.INFO, logger="guides_pl.experiments.ray_arms"):
        report = _run(config, tmp_path, "--backend", "ray", "--parallel-arms")
    # 1 fine-tune + 3 rollout stages, each a Ray task (the arms' folders written by Ray's workers)
    assert any("4 stages as Ray tasks (1 CPUs, 0 GPUs each" in r.getMessage() for r in caplog.records)
    _assert_same_experiment(tmp_path, report, local, local_report)


@pytest.mark.slow
def test_parallel_arms_asking_more_than_the_cluster_has_stop_before_any_task(ray_instance, config: Path,
                                                                           tmp_path: Path, capsys) -> None:
    argv = ["--config", str(config), "--output-dir", str(tmp_path), "--backend", "ray", "--parallel-arms",
            "--parallel_arms.cpus", "3"]
    assert experiment_cli.main(argv) == 2
    assert "parallel_arms.cpus=3: the Ray cluster has 2 CPUs, so no task could start" in capsys.readouterr().err
    assert not (tmp_path / "small").exists()


@pytest.mark.slow
def test_a_ray_run_reuses_the_local_runs_cached_arms(ray_instance, config: Path, local_run,
                                                     tmp_path: Path) -> None:
    """The backend and address are outside the cache keys (`experiments/cache.py`): a Ray run
    into the local run's folder retrains and rolls out nothing, and moves nothing aside (a stage
    run again would rewrite its record with this run's timings)."""
    import shutil

    local, local_report = local_run
    shutil.copytree(local, tmp_path, dirs_exist_ok=True)  # the module's local run stays as it was
    before = {p: p.read_bytes() for name in ("train.json", "rollouts.json", "final.ckpt")
              for p in (tmp_path / "small").rglob(name)}
    report = _run(config, tmp_path, "--backend", "ray", "--parallel-arms", "--parallel_arms.cpus", "2")
    assert {p: p.read_bytes() for p in before} == before and len(before) == 5
    assert not list((tmp_path / "small").rglob("*.stale-*"))
    assert _table(report) == _table(local_report)


@pytest.mark.slow
def test_rollouts_on_ray_give_the_local_table_episode_for_episode(ray_instance, config: Path, local_run,
                                                                   tmp_path: Path) -> None:
    local, local_report = local_run
    report = _run(config, tmp_path, "--backend", "ray")
    _assert_same_experiment(tmp_path, report, local, local_report)
    # the episodes ran on Ray actors (the local run's in its own process: worker -1)
    workers = {json.loads(p.read_text())["episodes"][0]["worker"] for p in (tmp_path / "small").rglob("rollouts.json")}
    assert workers != {-1}


def test_parallel_arms_need_the_ray_backend(tmp_path: Path, capsys) -> None:
    """Refused before any fine-tune (it needs no ray installed to say so)."""
    config = tmp_path / "small.yaml"
    config.write_text(yaml.safe_dump(control_experiment("small", tmp_path / "base.ckpt", tmp_path / "d.hdf5", tmp_path)))
    argv = ["--config", str(config), "--output-dir", str(tmp_path), "--parallel-arms"]
    assert experiment_cli.main(argv) == 2
    assert "parallel_arms.enabled: arms run as Ray tasks; it needs rollout.backend ray" in capsys.readouterr().err
    assert not (tmp_path / "small").exists()
