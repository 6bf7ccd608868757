"""Rollout runner: demo replay succeeds, seeds fix results whatever the worker count, a killed or
hung worker is replaced and its episode rerun, bad input fails episodes with a reason, and
`guides-pl evaluate` prints the same table twice."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py
import pytest
import torch

from guides_pl.evaluation.report import format_table
from guides_pl.evaluation.results import RolloutConfigError
from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
from guides_pl.evaluation.specs import (
    MissingEnvMetadata,
    PolicySpec,
    env_args_from_checkpoint,
    env_args_from_dataset,
)

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


def _outcomes(result) -> list[tuple]:
    return [(e.index, e.seed, e.success, e.length, e.reason, e.episode_return) for e in result.episodes]


@pytest.fixture(scope="module")
def trained_ckpt(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny BC-Transformer trained for 3 gradient steps on the Lift demos (a real Lightning .ckpt)."""
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.lightning_modules import BCTransformerModule

    out = tmp_path_factory.mktemp("ckpt")
    pl.seed_everything(0)
    dm = RobomimicDataModule(str(lift_hdf5), obs_keys=LOW_DIM, frame_stack=4, seq_length=1, batch_size=8)
    module = BCTransformerModule(config=dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2),
                                 epoch_every_n_steps=3, lr=1e-3)
    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, datamodule=dm)
    path = out / "lift_bc.ckpt"
    trainer.save_checkpoint(path)
    return path


def _variant(src: Path, dst: Path, edit) -> Path:
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    edit(ckpt)
    torch.save(ckpt, dst)
    return dst


def _shaped(env_args: dict) -> dict:
    # Dense reward: the return is a continuous function of the whole trajectory, so equal
    # returns mean equal trajectories.
    return {**env_args, "env_kwargs": {**env_args["env_kwargs"], "reward_shaping": True}}


def test_replaying_demos_succeeds(lift_hdf5: Path, caplog) -> None:
    with h5py.File(lift_hdf5, "r") as f:
        lengths = [int(f[f"data/demo_{i}/actions"].shape[0]) for i in range(2)]
    spec = PolicySpec("replay", options={"dataset": str(lift_hdf5)})
    with caplog.at_level("INFO", logger="guides_pl.evaluation.rollout"):
        result = run_rollouts(spec, env_args_from_dataset(lift_hdf5), RolloutConfig(n_episodes=2, horizon=200, n_workers=0))
    assert [(e.success, e.reason) for e in result.episodes] == [(True, "success")] * 2
    # one plain progress line per episode for commands that log (experiment)
    assert [r.getMessage().split(" (seed")[0] for r in caplog.records
            if r.name == "guides_pl.evaluation.rollout"] == ["Lift: episode 1/2", "Lift: episode 2/2"]
    # Open-loop replay from the stored initial state succeeds within the demo's own length
    # (the expert may record a few steps past the first successful one).
    assert all(0 < e.length <= n for e, n in zip(result.episodes, lengths, strict=True))
    e = result.episodes[0]
    assert e.time_env_s > 0 and e.time_policy_s >= 0 and e.time_instructor_s == 0 and e.guidance is None
    assert result.summary()["success_rate"] == 1.0


@pytest.mark.slow  # end to end (~25-40 s on 2 cores): CI runs it in the slow part
def test_seeds_fix_results_across_worker_counts_and_a_killed_worker_is_replaced(trained_ckpt: Path) -> None:
    env_args = _shaped(env_args_from_checkpoint(trained_ckpt))
    spec = PolicySpec("checkpoint", str(trained_ckpt))
    config = dict(n_episodes=4, horizon=30, seed=7)
    killed: list[int] = []

    def kill_episode_1(worker: int, pid: int, episode: int) -> None:
        if episode == 1 and not killed:
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)

    in_process = run_rollouts(spec, env_args, RolloutConfig(n_workers=0, **config))
    two_workers = run_rollouts(spec, env_args, RolloutConfig(n_workers=2, **config), on_episode_start=kill_episode_1)

    assert len(killed) == 1
    (event,) = two_workers.worker_events
    assert (event.kind, event.episode, event.pid, event.exitcode) == ("crashed", 1, killed[0], -signal.SIGKILL)
    assert [e.attempts for e in two_workers.episodes] == [1, 2, 1, 1]
    assert _outcomes(two_workers) == _outcomes(in_process)
    assert [e.seed for e in in_process.episodes] == [7, 8, 9, 10]
    assert len({e.episode_return for e in in_process.episodes}) == 4  # seeds give different episodes
    assert format_table([two_workers]) == format_table([in_process])


@contextmanager
def _fails_after(seconds: int, what: str) -> Iterator[None]:
    """Raise in the main thread after `seconds` s: a run that would wait forever fails instead
    (the scheduler's `finally` kills its workers)."""
    def expire(signum: int, frame: object) -> None:
        raise AssertionError(f"{what}: still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.slow
def test_hung_worker_times_out_and_its_episode_is_rerun(lift_hdf5: Path) -> None:
    spec = PolicySpec("replay", options={"dataset": str(lift_hdf5)})
    env_args = env_args_from_dataset(lift_hdf5)
    reference = run_rollouts(spec, env_args, RolloutConfig(n_episodes=2, horizon=200, n_workers=0))
    # The episode timeout scales with the episodes just measured on this machine at its present
    # load (their slowest includes building the env): a fixed 20 s was once too short for a real
    # rerun episode under load (an episode is mostly its env reset: ~5-7 s at load 3, niced).
    # A stopped worker never finishes, whatever the limit.
    timeout = max(20.0, 10 * max(e.time_total_s for e in reference.episodes))
    stopped: list[int] = []

    def hang(worker: int, pid: int, episode: int) -> None:
        if episode == 0 and not stopped:
            stopped.append(pid)
            os.kill(pid, signal.SIGSTOP)  # the process exists but makes no progress

    config = RolloutConfig(n_episodes=2, horizon=200, n_workers=1, episode_timeout_s=timeout)
    # without the episode timeout the run would wait on the stopped worker forever
    limit = int(2 * config.startup_timeout_s + 3 * timeout) + 60
    with _fails_after(limit, "the hung worker was not timed out"):
        result = run_rollouts(spec, env_args, config, on_episode_start=hang)
    (event,) = result.worker_events
    assert (event.kind, event.episode, event.pid) == ("timeout", 0, stopped[0])
    assert event.detail == f"no result after {timeout:.0f} s"
    assert [(e.success, e.attempts) for e in result.episodes] == [(True, 2), (True, 1)]
    assert _outcomes(result) == _outcomes(reference)  # the rerun is the episode its seed gives


def test_bad_input_fails_episodes_with_reasons(trained_ckpt: Path, tmp_path: Path) -> None:
    env_args = env_args_from_checkpoint(trained_ckpt)
    cfg = RolloutConfig(n_episodes=2, horizon=20, n_workers=0)

    def nan_stats(ckpt: dict) -> None:  # e.g. a std computed over a constant action dim
        ckpt["state_dict"]["policy.normalizer.fields.actions.offset"].fill_(float("nan"))

    nan_ckpt = _variant(trained_ckpt, tmp_path / "nan.ckpt", nan_stats)
    res = run_rollouts(PolicySpec("checkpoint", str(nan_ckpt)), env_args, cfg)
    assert [(e.success, e.length) for e in res.episodes] == [(False, 0)] * 2
    assert all(e.reason == "nan_action: non-finite action at step 0" for e in res.episodes)

    # A policy or env that cannot be built is a configuration error: by default the run stops at
    # the first episode; recorded per episode only when asked for.
    record = RolloutConfig(n_episodes=2, horizon=20, n_workers=0, stop_on_config_error=False)
    res = run_rollouts(PolicySpec("checkpoint", str(trained_ckpt)), {**env_args, "env_name": "NoSuchEnv"}, record)
    assert all(e.reason.startswith("env_error: ValueError: unknown robosuite environment 'NoSuchEnv'")
               and e.config_error for e in res.episodes)
    assert res.summary()["errors"] == 2
    with pytest.raises(RolloutConfigError, match=r"episode 0 \(seed 0\) could not run: env_error.*'NoSuchEnv'"):
        run_rollouts(PolicySpec("checkpoint", str(trained_ckpt)), {**env_args, "env_name": "NoSuchEnv"}, cfg)

    res = run_rollouts(PolicySpec("checkpoint", str(tmp_path / "missing.ckpt")), env_args, record)
    assert all(e.reason.startswith("policy_error: FileNotFoundError") for e in res.episodes)
    started: list[int] = []
    with pytest.raises(RolloutConfigError, match="policy_error: FileNotFoundError"):  # workers stop too
        run_rollouts(PolicySpec("checkpoint", str(tmp_path / "missing.ckpt")), env_args,
                     RolloutConfig(n_episodes=6, horizon=20, n_workers=1),
                     on_episode_start=lambda w, pid, i: started.append(i))
    assert started == [0]

    def drop_env(ckpt: dict) -> None:
        ckpt["guides_pl"]["env_args"] = None

    bare = _variant(trained_ckpt, tmp_path / "bare.ckpt", drop_env)
    with pytest.raises(MissingEnvMetadata, match=r"bare\.ckpt.*checkpoint\['guides_pl'\]\['env_args'\]"):
        env_args_from_checkpoint(bare)
    res = run_rollouts(PolicySpec("checkpoint", str(bare)), None, record)
    assert [e.reason for e in res.episodes] == ["no_env_metadata"] * 2
    with pytest.raises(RolloutConfigError, match="no env metadata"):
        run_rollouts(PolicySpec("checkpoint", str(bare)), None, cfg)


@pytest.mark.slow  # end to end (~25-40 s on 2 cores): CI runs it in the slow part
def test_evaluate_cli_prints_the_same_table_twice(trained_ckpt: Path, tmp_path: Path, capsys) -> None:
    from guides_pl.evaluation.evaluate_cli import main

    env_json = json.dumps(_shaped(env_args_from_checkpoint(trained_ckpt)))
    tables, docs = [], []
    for k in range(2):
        out = tmp_path / f"run{k}"
        argv = ["--ckpt", str(trained_ckpt), "--episodes", "2", "--workers", "0", "--horizon", "25", "--seed", "3",
                "--env-args", env_json, "--videos", "1", "--video-size", "64", "--out", str(out), "--quiet"]
        assert main(argv) == 0
        tables.append(capsys.readouterr().out)
        docs.append(json.loads((out / "result.json").read_text()))
        assert (out / "success.png").stat().st_size > 0
        videos = list((out / "videos").rglob("*.mp4"))
        assert [v.name for v in videos] == ["episode_0000.mp4"] and videos[0].stat().st_size > 1000
    assert tables[0] == tables[1]
    assert tables[0].splitlines()[0].split()[:4] == ["task", "episodes", "success", "95%"]
    assert "Lift" in tables[0].splitlines()[2]
    strip = lambda doc: [{k: v for k, v in e.items() if not k.startswith("time_") and k != "video"}  # noqa: E731
                         for e in doc["runs"][0]["episodes"]]
    assert strip(docs[0]) == strip(docs[1]) and [e["seed"] for e in strip(docs[0])] == [3, 4]
    assert docs[0]["runs"][0]["summary"]["time_per_step_ms"]["policy"] > 0


def test_evaluate_cli_usage_errors(tmp_path: Path, capsys) -> None:
    from guides_pl.evaluation.evaluate_cli import main

    assert main(["--episodes", "2"]) == 2
    assert "give --ckpt" in capsys.readouterr().err
    assert main(["--ckpt", str(tmp_path / "nope.ckpt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
