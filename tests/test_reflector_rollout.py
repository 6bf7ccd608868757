"""GUIDES + Reflector in a real Lift env: the Reflector wraps the Instructor of the guided rollout
policy, stores the pairs of a successful episode, and a second run (new process state, same
store) retrieves them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="module")
def guides_and_instructor(tiny_guides_ckpt: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory,
                          fit_tiny_instructor) -> tuple[Path, Path]:
    """(the tiny GUIDES checkpoint, a saved tiny Instructor trained to answer one parsed pair)."""
    from guides_pl.instructor.prompt import build_messages, format_answer

    ckpt, _ = tiny_guides_ckpt
    root = tmp_path_factory.mktemp("reflective")
    # A tiny Instructor that answers one well-formed pair on this env's frames, so the Reflector
    # has parsed pairs to store: trained on the first frames of the rollout the test makes.
    from guides_pl.envs.factory import make_env
    from guides_pl.evaluation.specs import env_args_from_checkpoint

    env = make_env(env_args_from_checkpoint(str(ckpt.with_name("base.ckpt"))), camera="agentview", image_size=32,
                   seed=0)
    obs = env.reset(seed=0)
    frames = []
    for _ in range(6):
        frames.append((obs["agentview_image"], {k: obs[k] for k in ("robot0_eef_pos", "robot0_gripper_qpos")}))
        obs, *_ = env.step(np.zeros(env.action_dim))
    env.close()
    pair = ("The gripper is open above the cube.", "Lower the gripper to the cube.")
    task = "pick up the cube and lift it"
    msgs = [build_messages(task, state) for _, state in frames]
    inst = fit_tiny_instructor([" ".join(pair)], msgs, [img for img, _ in frames], [format_answer(*pair)] * len(frames),
                               target_loss=0.05)
    inst.save_pretrained(root / "instructor")
    return ckpt, root / "instructor"


def _run_steps(policy, n: int) -> None:
    from guides_pl.envs.factory import make_env
    from guides_pl.evaluation.specs import env_args_from_checkpoint

    env = make_env(env_args_from_checkpoint(policy.guided.model.path), camera=list(policy.cameras),
                   image_size=policy.image_size, seed=0)
    try:
        policy.bind_env(env)  # the Instructor's camera is rendered through it, on query steps
        obs = env.reset(seed=0)
        policy.reset()
        for _ in range(n):
            obs, *_ = env.step(policy(obs))
    finally:
        env.close()


def test_reflective_policy_stores_successes_and_second_run_retrieves(guides_and_instructor, tmp_path: Path):
    from guides_pl.reflector.memory import ExecutionLog
    from guides_pl.reflector.rollout import from_spec

    ckpt, instructor = guides_and_instructor
    store = tmp_path / "memory.sqlite"
    refl = {"store": str(store), "tau": 1.0, "k": 2, "embedder": "hashing"}  # τ = 1: every query reflects
    opts = {"source": "instructor", "instructor": {"checkpoint": str(instructor), "camera": "agentview"},
            "gate": "phi", "tau_sim": 2.0, "image_size": 32}  # τ_sim > 1: query every step

    run1 = from_spec(str(ckpt), reflector=refl, **opts)
    _run_steps(run1, 4)
    stats1 = run1.episode_stats()
    assert stats1["reflector_steps"] == 4 and stats1["reflector_triggered"] == 4
    assert stats1["reflector_no_examples"] == 4  # empty log: nothing to retrieve yet
    run1.end_episode(True)
    run1.reflector.memory.close()
    n_stored = ExecutionLog(store, read_only=True, embedder=None).stats()["records"]
    assert n_stored >= 1

    run2 = from_spec(str(ckpt), reflector=refl, **opts)  # a fresh policy on the same persistent log
    _run_steps(run2, 3)
    stats2 = run2.episode_stats()
    assert stats2["reflector_reprompted"] == 3 and stats2["reflector_no_examples"] == 0
    assert 0.0 <= stats2["reflector_conf_after"] <= 1.0
    run2.end_episode(False)  # a failed episode stores nothing
    assert run2.reflector.memory.stats()["records"] == n_stored


def test_reflector_needs_the_instructor_source(guides_and_instructor, tmp_path: Path):
    from guides_pl.reflector.rollout import from_spec

    ckpt, _ = guides_and_instructor
    with pytest.raises(ValueError, match="source must be 'instructor'"):
        from_spec(str(ckpt), reflector={"store": str(tmp_path / "m.sqlite")}, source="random")
