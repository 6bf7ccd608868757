"""GUIDES + Reflector in a real Lift env: the Reflector wraps the Instructor of the guided rollout
policy, stores the pairs of a successful episode, and a second run (new process state, same
store) retrieves them."""

from __future__ import annotations

import re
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


@pytest.mark.slow  # end to end (~25-40 s on 2 cores): CI runs it in the slow part
def test_answers_the_reflector_changes_are_checked_against_the_expert_oracle(
        tiny_guides_ckpt: tuple[Path, Path], fit_tiny_instructor, tmp_path: Path) -> None:
    """Issue 34, item 5: the share of changed answers that agree with the fresh expert oracle.
    A tiny Instructor answers A alone and B when shown the log's example B, so with τ = 1 every
    query is reflected and changed; every step is recorded (agreement_every 1), so the counts of
    the changed answers must be the step records' own agreement, after (B) and before (A)."""
    from guides_pl.envs.factory import make_env
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
    from guides_pl.evaluation.specs import PolicySpec, env_args_from_checkpoint
    from guides_pl.experiments.diagnostics.entries import experiment_entry
    from guides_pl.guidance.oracle import instructions_agree
    from guides_pl.instructor.prompt import build_messages, format_answer, format_examples_text
    from guides_pl.reflector.embed import HashingEmbedder
    from guides_pl.reflector.memory import ExecutionLog

    ckpt, labeled = tiny_guides_ckpt
    env_args = env_args_from_checkpoint(str(ckpt.with_name("base.ckpt")))
    env = make_env(env_args, camera="agentview", image_size=32, seed=0)
    obs, frames = env.reset(seed=0), []
    for _ in range(4):
        frames.append((obs["agentview_image"], {k: obs[k] for k in ("robot0_eef_pos", "robot0_gripper_qpos")}))
        obs, *_ = env.step(np.zeros(env.action_dim))
    env.close()
    task = "pick up the cube and lift it"
    pair_a = ("The gripper is open above the cube.", "Lower the gripper to the cube.")
    pair_b = ("The gripper is around the cube.", "Close the gripper.")
    context = format_examples_text([pair_b])
    msgs = [build_messages(task, s) for _, s in frames] + [build_messages(task, s, extra_context=context)
                                                           for _, s in frames]
    inst = fit_tiny_instructor([" ".join(pair_a + pair_b), context], msgs, [img for img, _ in frames] * 2,
                               [format_answer(*pair_a)] * 4 + [format_answer(*pair_b)] * 4, target_loss=0.02)
    inst.save_pretrained(tmp_path / "instructor")
    store = tmp_path / "memory.sqlite"
    log = ExecutionLog(store, embedder=HashingEmbedder())
    log.add_many(task, [pair_b], sources=["demo"])
    log.close()

    options = {"source": "instructor", "instructor": {"checkpoint": str(tmp_path / "instructor"), "camera": "agentview"},
               "gate": "phi", "tau_sim": 2.0, "image_size": 32, "dataset": str(labeled),
               "reflector": {"store": str(store), "tau": 1.0, "k": 1, "embedder": "hashing"},
               "record_oracle_agreement": True, "agreement_every": 1}
    result = run_rollouts(PolicySpec(experiment_entry("reflective"), str(ckpt), options), env_args,
                          RolloutConfig(n_episodes=1, horizon=4, seed=0, n_workers=0))
    ep = result.episodes[0]
    stats, steps = ep.guidance, ep.steps
    assert stats["reflector_changed"] == stats["revised_checked"] == ep.length == 4, (stats, steps)
    assert set(steps["instruction"]) == {pair_b[1]}
    assert stats["revised_agree"] == sum(steps["agree"])
    assert stats["revised_agree_exact"] == sum(steps["agree_exact"])
    assert stats["revised_before_agree"] == sum(instructions_agree(pair_a[1], o) for o in steps["oracle"])
    assert len(steps["agree"]) == 4  # the checks add no step records

    # without a Reflector the counts are absent: an Instructor arm's stats are as before
    plain = {k: v for k, v in options.items() if k != "reflector"}
    ep = run_rollouts(PolicySpec(experiment_entry("guided"), str(ckpt), plain), env_args,
                      RolloutConfig(n_episodes=1, horizon=2, seed=0, n_workers=0)).episodes[0]
    assert "revised_checked" not in ep.guidance and "instruction_agreement" in ep.guidance


def test_the_reflective_policy_answers_every_hook_the_runner_calls_on_a_guided_one() -> None:
    """The rollout worker reads optional hooks with getattr: one the wrapper lacks is skipped
    silently (it lacked `start_episode`, so a shadow oracle kept one expert style, and
    `episode_steps`, so a Reflector arm's rollouts.json had no agreement records)."""
    import inspect

    from guides_pl.evaluation import worker
    from guides_pl.guidance.rollout_policy import GuidedRolloutPolicy
    from guides_pl.reflector.rollout import ReflectiveRolloutPolicy

    read = set(re.findall(r'getattr\(policy, "(\w+)"', inspect.getsource(worker)))
    assert {"bind_env", "start_episode", "episode_stats", "episode_steps", "end_episode"} <= read
    for hook in read:
        if hasattr(GuidedRolloutPolicy, hook):
            assert callable(getattr(ReflectiveRolloutPolicy, hook, None)), hook
