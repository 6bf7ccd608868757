"""The guided rollout policy in a real robosuite Lift env: sources, gate, stats, control arm."""

from __future__ import annotations

import shutil
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch

from guides_pl.guidance.finetune import GuidanceFinetune
from guides_pl.guidance.instructions import OracleSource, RandomSource, read_label_vocabulary
from guides_pl.guidance.rollout_policy import from_spec


@pytest.fixture(scope="module")
def labeled(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from guides_pl.instructor.label_cli import main as label_main

    path = tmp_path_factory.mktemp("rollout") / "lift_labeled.hdf5"
    shutil.copy(lift_hdf5, path)
    assert label_main(["--data", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def checkpoints(labeled: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.lightning_modules import BCTransformerModule

    root = tmp_path_factory.mktemp("rollout_ckpts")

    def trainer(**kw) -> pl.Trainer:
        return pl.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                          enable_model_summary=False, default_root_dir=str(root), **kw)

    def dm() -> RobomimicDataModule:
        return RobomimicDataModule(str(labeled), frame_stack=4, batch_size=16, train_filter_key=None, valid_filter_key=None)

    torch.manual_seed(0)
    base = BCTransformerModule(config={"embed_dim": 32, "num_layers": 1, "num_heads": 2, "context_length": 4},
                               epoch_every_n_steps=3)
    t = trainer(max_epochs=1)
    t.fit(base, dm())
    out = {"base": root / "base.ckpt"}
    t.save_checkpoint(str(out["base"]))
    for arm in ("aem", "none"):
        module = GuidanceFinetune(str(out["base"]), guidance=arm, aem={"d_aem": 8}, schedule_override=1, eta_budget=None)
        t = trainer(max_steps=4)
        t.fit(module, dm())
        out[arm] = root / f"{arm}.ckpt"
        t.save_checkpoint(str(out[arm]))
    return out


@pytest.fixture(scope="module")
def env(labeled: Path):
    import json

    import h5py

    from guides_pl.envs.factory import make_env  # after torch (imported above): EGL + triton order

    with h5py.File(labeled, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
    e = make_env(env_args, camera=["agentview"], image_size=32)
    yield e
    e.close()


def _episode(policy, env, steps: int, seed: int = 0) -> list[np.ndarray]:
    obs = env.reset(seed=seed)
    policy.reset()
    actions = []
    for _ in range(steps):
        a = policy(obs)
        assert a.shape == (7,) and np.all(np.isfinite(a))
        obs, *_ = env.step(a)
        actions.append(a)
    return actions


def test_oracle_guided_rollout_reports_gate_and_time(checkpoints, labeled, env) -> None:
    policy = from_spec(str(checkpoints["aem"]), source="demo_oracle", dataset=str(labeled), tau_sim=0.95, gate="phi")
    assert policy.gate.backend == "phi" and policy.task
    _episode(policy, env, 12)
    stats = policy.episode_stats()
    assert stats["planning_steps"] == 12  # BC plans every step
    assert 1 <= stats["instructor_queries"] <= 12
    assert stats["query_rate"] == pytest.approx(stats["instructor_queries"] / 12)
    assert stats["instructor_time_s"] > 0
    vocab = set(read_label_vocabulary([labeled]))
    assert set(policy.instructions) <= vocab
    # τ_sim = 1 queries every step; τ_sim = -1 only once.
    for tau, expected in ((1.0, 12), (-1.0, 1)):
        policy.gate.tau_sim = tau
        _episode(policy, env, 12)
        assert policy.episode_stats()["instructor_queries"] == expected


def test_oracle_returns_the_label_of_the_matching_expert_frame(labeled) -> None:
    import h5py

    oracle = OracleSource([labeled])
    with h5py.File(labeled, "r") as f:
        g = f["data/demo_1"]
        t = len(g["actions"]) // 2
        obs = {k: g["obs"][k][t] for k in ("robot0_eef_pos", "robot0_gripper_qpos", "object")}
        want = g["instructions/next_action"][t].decode()
    assert oracle(obs, "") == want


def test_random_source_is_reproducible_and_in_vocabulary(labeled) -> None:
    vocab = read_label_vocabulary([labeled])
    a, b = RandomSource(vocab, seed=3), RandomSource(vocab, seed=3)
    a.reset()
    b.reset()
    xs = [a({}, "") for _ in range(20)]
    assert xs == [b({}, "") for _ in range(20)] and set(xs) <= set(vocab) and len(set(xs)) > 1


def test_random_source_draws_from_the_episode_seed_not_the_worker_history(labeled) -> None:
    """Episode 7001 gets the same labels on a worker that ran 7000 before it as on one that did
    not: the can's random-label arm, re-run with 2 workers, once differed on 4 of 50 episodes
    because the stream followed each worker's reset count."""
    vocab = read_label_vocabulary([labeled])
    a, b = RandomSource(vocab, seed=3), RandomSource(vocab, seed=3)

    def episode(src: RandomSource, seed: int) -> list[str]:
        src.reset()  # the worker's order: reset, then start_episode
        src.start_episode(0, seed)
        return [src({}, "") for _ in range(20)]

    episode(a, 7000)
    assert episode(a, 7001) == episode(b, 7001)
    assert episode(b, 7002) != episode(a, 7001)
    other = RandomSource(vocab, seed=4)
    assert episode(other, 7001) != episode(a, 7001)  # the source's own seed still counts


def test_control_arm_rollout_needs_no_source_and_zero_guidance_matches(checkpoints, env) -> None:
    from guides_pl.policies.rollout import GuidablePolicyRollout

    control = from_spec(str(checkpoints["none"]), source="none")
    assert control.source is None
    torch.manual_seed(0)
    guided = _episode(control, env, 5)
    assert "query_rate" not in control.episode_stats()
    # g = None: the guided path acts exactly as the policy stepped on its own (the base rollout)
    torch.manual_seed(0)
    plain = _episode(GuidablePolicyRollout(control.policy, control.obs_shapes), env, 5)
    np.testing.assert_array_equal(np.stack(guided), np.stack(plain))
    with pytest.raises(ValueError, match="instruction source"):
        from_spec(str(checkpoints["aem"]), source="none")


def test_instructor_source_in_the_loop(checkpoints, env, tmp_path) -> None:
    # The Instructor VLM without motion fine-tune (tiny, offline): the real generate() path.
    policy = from_spec(str(checkpoints["aem"]), source="instructor",
                       instructor={"zero_shot": True, "image_size": 32, "camera": "agentview"}, tau_sim=0.95, gate="phi")
    # φ gate: the Instructor's camera is rendered only on query steps (here the env renders it anyway)
    assert policy.cameras == () and policy.lazy_cameras == ("agentview",)
    _episode(policy, env, 3)
    stats = policy.episode_stats()
    assert stats["instructor_queries"] >= 1 and stats["instructor_time_s"] > 0
    assert all(isinstance(s, str) for s in policy.instructions)


def test_analyze_tsne_writes_png_and_points(checkpoints, labeled, tmp_path) -> None:
    import json

    from guides_pl.experiments.analyze_cli import main as analyze

    out = tmp_path / "tsne.png"
    assert analyze(["tsne", "--ckpt", str(checkpoints["aem"]), "--data", str(labeled), "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    points = json.loads(out.with_suffix(".json").read_text())["points"]
    vocab = read_label_vocabulary([labeled])
    assert sorted(p["instruction"] for p in points) == sorted(v for v in vocab if v)
    assert {p["verb"] for p in points} <= {"approach", "align", "descend", "grasp", "lift", "carry", "place",
                                           "release", "push", "pull", "retreat", "hold", "other"}
    assert analyze(["tsne", "--ckpt", str(checkpoints["none"]), "--data", str(labeled), "--out", str(out)]) == 2
