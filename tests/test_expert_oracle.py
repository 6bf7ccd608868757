"""The expert oracle: exact snapshot / restore of robosuite envs, resumable experts, labels that
match the demos' own kinematic labels, and the per-step agreement record of guided rollouts."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from guides_pl.envs.experts import get_expert
from guides_pl.envs.factory import default_env_args, make_env
from guides_pl.envs.snapshot import cameras_off, fingerprint, restore, snapshot
from guides_pl.experiments.diagnostics.entries import experiment_entry
from guides_pl.guidance.oracle import LABEL_KEYS, ExpertOracle, instructions_agree, replay_with_oracle
from guides_pl.instructor.labelers import action_verb

#: the guided policy as an experiment builds it (its diagnostics: agreement recording, corruption)
GUIDED = experiment_entry("guided")


def _same(a: dict, b: dict) -> bool:
    return sorted(a) == sorted(b) and all(np.array_equal(a[k], b[k]) for k in a)


def _twins(task: str, camera: list[str] | None, seed: int, warmup: np.ndarray):
    envs = [make_env(default_env_args(task), camera=camera, image_size=32) for _ in range(2)]
    for e in envs:
        e.reset(seed=seed)
        for a in warmup:
            e.step(a)
    return envs


def test_restore_after_a_lookahead_gives_the_same_next_steps_bitwise() -> None:
    """Lift with a camera: twin envs, one looks 5 expert steps ahead (gripper closing, cameras off)
    and is restored; the next 6 steps are bitwise the twin's (images included). Restoring only
    MuJoCo's state instead (what `reset_to` does) diverges: robosuite's Python state matters."""
    rng = np.random.default_rng(0)
    warm = rng.uniform(-0.5, 0.5, (6, 7))
    warm[:, 6] = -1.0
    then = rng.uniform(-0.5, 0.5, (6, 7))
    ref, env = _twins("Lift", ["agentview"], 3, warm)
    try:
        assert fingerprint(ref) == fingerprint(env)
        snap = snapshot(env)
        with cameras_off(env):
            for _ in range(5):
                obs, *_ = env.step(np.array([0, 0, -0.5, 0, 0, 0, 1.0]))  # close the gripper while moving
                assert "agentview_image" not in obs  # nothing rendered during the look-ahead
        restore(env, snap)  # checked against the snapshot's digests (raises on any difference)
        for a in then:
            o_ref, r_ref, _, _ = ref.step(a)
            o, r, _, _ = env.step(a)
            assert _same(o_ref, o) and r_ref == r and "agentview_image" in o
        assert fingerprint(ref) == fingerprint(env)

        # the same look-ahead undone with MuJoCo's state alone
        flat = env.get_state()
        with cameras_off(env):
            for _ in range(5):
                env.step(np.array([0, 0, -0.5, 0, 0, 0, 1.0]))
        env.env.sim.set_state_from_flattened(flat)
        env.env.sim.forward()
        o_ref, *_ = ref.step(then[0])
        o, *_ = env.step(then[0])
        assert not np.array_equal(o_ref["robot0_gripper_qpos"], o["robot0_gripper_qpos"])
    finally:
        ref.close()
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Stack", "PickPlaceCan", "Door", "NutAssemblySquare"])
def test_restore_is_exact_on_the_other_tasks(task: str) -> None:
    rng = np.random.default_rng(1)
    warm, then = rng.uniform(-0.5, 0.5, (4, 7)), rng.uniform(-0.5, 0.5, (4, 7))
    ref, env = _twins(task, None, 5, warm)
    try:
        snap = snapshot(env)
        for a in rng.uniform(-1, 1, (5, 7)):
            env.step(a)
        restore(env, snap)
        for a in then:
            assert _same(ref.step(a)[0], env.step(a)[0])
    finally:
        ref.close()
        env.close()


def test_a_restore_that_misses_python_state_is_caught() -> None:
    env = make_env(default_env_args("Lift"), camera=None)
    try:
        env.reset(seed=0)
        snap = snapshot(env)
        env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
        restore(env, snap)
        snap.python = [p for p in snap.python if p[1] != "timestep"]  # forget one counter
        env.step(np.zeros(7))
        with pytest.raises(RuntimeError, match="timestep"):
            restore(env, snap)
    finally:
        env.close()


@pytest.fixture(scope="module")
def labeled(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from guides_pl.instructor.label_cli import main as label_main

    path = tmp_path_factory.mktemp("oracle") / "lift_labeled.hdf5"
    shutil.copy(lift_hdf5, path)
    assert label_main(["--data", str(path)]) == 0
    return path


@pytest.mark.slow
def test_oracle_label_at_demo_states_matches_the_demo_labels(labeled: Path) -> None:
    """Replays two collected demos (their expert, their episode seed) and asks the oracle at
    every step. The replay stays the demo (the look-aheads leave no trace: 100+ restores, each
    bitwise-checked), and the oracle's Next-Action verb equals the stored kinematic label at most
    steps. The oracle's expert has the demo's style (its variety and episode seed): on the four
    demos of `lift_hdf5`, 95.8% (272/284) of steps agree, against 92.6% with the nominal expert it
    used to resume (the misses are phase boundaries, where a resumed expert's timing differs)."""
    import h5py

    with h5py.File(labeled, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        demos = []
        for name in ("demo_0", "demo_1"):
            g = f["data"][name]
            demos.append((int(g.attrs["seed"]), {k: g["obs"][k][()] for k in LABEL_KEYS},
                          [s.decode() for s in g["instructions/next_action"][()]]))
    env = make_env(env_args, camera=[])
    oracle = ExpertOracle()
    agree = total = 0
    try:
        for seed, stored, labels in demos:
            for t, obs, answer in replay_with_oracle(env, oracle, seed, len(labels)):
                for k in LABEL_KEYS:
                    np.testing.assert_allclose(obs[k], stored[k][t], atol=1e-9)
                agree += action_verb(answer) == action_verb(labels[t])
                total += 1
            assert oracle.n_queries == len(labels)
    finally:
        env.close()
    assert total > 100 and agree / total >= 0.93, f"oracle agrees with the demo labels on {agree}/{total} steps"


def test_a_recovering_oracle_labels_the_new_attempt_after_a_drop() -> None:
    """Lift: the nominal expert grasps and lifts the cube, then the gripper opens and the cube
    falls. The expert, resumed, goes back to the cube; the whole-history label still says
    "Retreat" (the labeler's grasp history: once released, always released), the recovering
    oracle says what the expert does. Before the drop both oracles give the same labels."""
    env = make_env(default_env_args("Lift"), camera=[])
    try:
        obs = env.reset(seed=3)
        expert = get_expert("Lift")
        expert.reset(env, 3)
        whole, recovering = (ExpertOracle(check_restore=False, variety=0.0),
                             ExpertOracle(check_restore=False, recover=True, variety=0.0))
        for o in (whole, recovering):
            o.bind_env(env)
            o.reset()
        for _ in range(200):
            for o in (whole, recovering):
                o.observe(obs)
            assert whole.text() == recovering.text()
            obs, *_ = env.step(expert.act())
            if expert.phase == "lift" and obs["object"][2] > 0.9:
                break
        else:
            pytest.fail("the expert did not lift the cube in 200 steps")
        assert recovering.n_recovered == 0
        for _ in range(15):  # open the gripper, rising a little: the cube drops to the table
            obs, *_ = env.step(np.array([0, 0, 0.2, 0, 0, 0, -1.0]))
        assert obs["object"][2] < 0.85
        for o in (whole, recovering):
            o.observe(obs)
        assert action_verb(whole.text()) == "retreat"
        label = recovering.text()
        assert recovering.resumed_phase in ("approach", "descend")
        assert action_verb(label) == recovering.resumed_phase
        assert recovering.n_recovered == 1
    finally:
        env.close()


def test_a_hindsight_oracle_gives_the_training_label_of_the_step_k_back(labeled: Path) -> None:
    """`hindsight=True`: fed a demo's stored observations step by step, the label at step t is
    the stored training label of step t - k (k = the labeler's window), text for text, and the
    env is never stepped."""
    import h5py

    with h5py.File(labeled, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        g = f["data"]["demo_0"]
        stored = {k: g["obs"][k][()] for k in LABEL_KEYS}
        labels = [s.decode() for s in g["instructions/next_action"][()]]
    env = make_env(env_args, camera=[])
    try:
        env.reset(seed=0)
        before = fingerprint(env)
        oracle = ExpertOracle(hindsight=True)
        oracle.bind_env(env)
        oracle.reset()
        k = oracle.horizon
        answers = []
        for t in range(len(labels)):
            oracle.observe({key: v[t] for key, v in stored.items()})
            answers.append(oracle.text())
        assert fingerprint(env) == before
    finally:
        env.close()
    assert len(labels) > 3 * k and answers[k:] == labels[: len(labels) - k]
    assert all(action_verb(a) for a in answers[:k])  # before k steps: step 0 from a partial window


def test_agreement_is_by_phase_verb() -> None:
    assert instructions_agree("Lift the cube vertically.", "Lift the cube vertically.")
    assert instructions_agree("raise the cube", "Lift the cube vertically.")
    assert not instructions_agree("Grasp the cube by closing the gripper.", "Lift the cube vertically.")
    assert not instructions_agree(None, "Lift the cube vertically.")
    assert instructions_agree("The gripper is open.", "the gripper is open.", field="condition")


def test_guided_rollouts_record_instruction_oracle_and_agreement(tiny_guides_ckpt) -> None:
    """Through the rollout runner (in process): the random source with the oracle as a shadow
    labeler, and the expert oracle as the source (which agrees with itself at every step)."""
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
    from guides_pl.evaluation.specs import PolicySpec

    ckpt, data = tiny_guides_ckpt
    env_args = default_env_args("Lift")
    config = RolloutConfig(n_episodes=1, horizon=6, seed=0, n_workers=0)
    shadow = run_rollouts(PolicySpec(GUIDED, str(ckpt), {"source": "random", "dataset": str(data),
                                                            "record_oracle_agreement": True}), env_args, config)
    ep = shadow.episodes[0]
    assert ep.reason in ("horizon", "success"), ep.reason
    steps = ep.steps
    assert steps is not None and len(steps["instruction"]) == len(steps["oracle"]) == len(steps["agree"]) == ep.length
    assert all(isinstance(s, str) and action_verb(s) for s in steps["oracle"])
    assert steps["agree"] == [instructions_agree(i, o) for i, o in zip(steps["instruction"], steps["oracle"], strict=True)]
    summary = shadow.summary()
    assert summary["instruction_agreement"] == pytest.approx(np.mean(steps["agree"]))
    assert ep.guidance["oracle_time_s"] > 0 and json.dumps(shadow.to_dict())

    own = run_rollouts(PolicySpec(GUIDED, str(ckpt), {"source": "expert_oracle"}), env_args, config)
    ep = own.episodes[0]
    assert ep.reason in ("horizon", "success"), ep.reason
    assert ep.steps["instruction"] == ep.steps["oracle"] and own.summary()["instruction_agreement"] == 1.0
    assert ep.guidance["instructor_queries"] >= 1

    plain = run_rollouts(PolicySpec(GUIDED, str(ckpt), {"source": "random", "dataset": str(data)}), env_args, config)
    assert plain.episodes[0].steps is None and "instruction_agreement" not in plain.summary()

    # a hindsight source is not the expert: a look-ahead oracle beside it records the agreement,
    # and the source still sees every step (every_step: its history is the episode's)
    late = run_rollouts(PolicySpec(GUIDED, str(ckpt), {"source": "expert_oracle", "record_oracle_agreement": True,
                                                         "oracle": {"hindsight": True}}), env_args, config)
    ep = late.episodes[0]
    assert ep.reason in ("horizon", "success"), ep.reason
    assert ep.guidance["oracle_time_s"] > 0  # a shadow of its own
    assert all(action_verb(s) for s in ep.steps["instruction"] + ep.steps["oracle"])


def test_agreement_recording_leaves_the_rollout_unchanged(tiny_guides_ckpt) -> None:
    """Recording the on-policy agreement runs the oracle's look-ahead and restores the env; the
    episode must be the one the policy makes without it, whatever `agreement_every` is (the headline
    configs record every 4th or 10th step)."""
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
    from guides_pl.evaluation.specs import PolicySpec

    ckpt, data = tiny_guides_ckpt
    env_args = default_env_args("Lift")
    config = RolloutConfig(n_episodes=1, horizon=24, seed=3, n_workers=0)

    def run(**opts):
        spec = PolicySpec(GUIDED, str(ckpt), {"source": "random", "dataset": str(data), **opts})
        return run_rollouts(spec, env_args, config).episodes[0]

    every1 = run(record_oracle_agreement=True, agreement_every=1)
    every5 = run(record_oracle_agreement=True, agreement_every=5)
    plain = run()
    assert every1.length == every5.length == plain.length == 24, (every1.length, every5.length, plain.length)
    assert every1.episode_return == every5.episode_return == plain.episode_return
    assert len(every1.steps["instruction"]) == 24 and len(every5.steps["instruction"]) == 5
    # the instruction the policy held at steps 0, 5, 10, ... is the same with either recording rate
    assert every5.steps["instruction"] == every1.steps["instruction"][::5]
    assert every5.steps["oracle"] == every1.steps["oracle"][::5]
