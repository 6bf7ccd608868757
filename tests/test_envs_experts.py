"""Scripted experts: controller geometry, and each expert solving its task in robosuite."""

from __future__ import annotations

import numpy as np
import pytest

from guides_pl.data.tasks import parent_task
from guides_pl.envs.experts import EXPERTS, Style, get_expert
from guides_pl.envs.experts.base import (
    down_rotation,
    gripper_yaw,
    rot_z,
    rotvec,
    wrap_angle,
    yaw_from_quat_xyzw,
)
from guides_pl.envs.experts.door import axis_rotation


def test_rotation_helpers_are_consistent() -> None:
    rng = np.random.default_rng(0)
    for yaw in rng.uniform(-np.pi, np.pi, 20):
        assert np.isclose(wrap_angle(gripper_yaw(down_rotation(yaw)) - yaw), 0.0, atol=1e-9)
        r = down_rotation(yaw)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(r), 1.0)
        q = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])  # xyzw about z
        assert np.isclose(wrap_angle(yaw_from_quat_xyzw(q) - yaw), 0.0, atol=1e-9)
    for angle in (0.0, 0.3, 1.5, np.pi - 1e-3):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        np.testing.assert_allclose(rotvec(axis_rotation(axis, angle)), axis * angle, atol=1e-6)
    np.testing.assert_allclose(axis_rotation(np.array([0.0, 0.0, 1.0]), 0.7), rot_z(0.7), atol=1e-12)
    assert np.isclose(wrap_angle(3 * np.pi / 4, np.pi / 2), -np.pi / 4)


def test_style_variety() -> None:
    nominal = {Style.sample(np.random.default_rng(s), variety=0.0) for s in range(5)}
    assert len(nominal) == 1 and next(iter(nominal)).noise == 0.0
    varied = [Style.sample(np.random.default_rng(s)) for s in range(20)]
    speeds = np.array([s.speed for s in varied])
    assert speeds.min() >= 0.55 and speeds.max() <= 1.0 and speeds.std() > 0.05


def test_registry() -> None:
    assert set(EXPERTS) == {"Lift", "Stack", "PickPlaceCan", "Door", "NutAssemblySquare", "StackNarrow",
                            "PickPlaceCanNarrow"}
    with pytest.raises(ValueError, match="no scripted expert for 'Wipe'"):
        get_expert("Wipe")


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(EXPERTS))
def test_expert_solves_its_task(task: str) -> None:
    """Two seeded episodes per task, with the phases the instruction labeler expects, in order."""
    from guides_pl.envs.collect import iter_attempts

    expected = {
        "Lift": ("approach", "descend", "grasp", "lift"),
        "Stack": ("approach", "descend", "grasp", "lift", "carry", "place", "release", "retreat"),
        "PickPlaceCan": ("approach", "descend", "grasp", "lift", "carry", "place", "release", "retreat"),
        "Door": ("approach", "reach", "grasp", "turn handle", "pull", "release"),
        "NutAssemblySquare": ("approach", "descend", "grasp", "lift", "carry", "place", "release", "retreat"),
    }[parent_task(task)]  # a narrow-placement variant runs its parent's expert
    for _, ep in iter_attempts(task, seed=0, n_attempts=2, record=False):
        assert ep.success, f"{task} failed on episode seed {ep.seed}"
        firsts = [ep.phases.index(p) for p in expected]
        assert firsts == sorted(firsts), ep.phases


def test_pick_place_can_is_carried_over_the_bin_walls() -> None:
    """An episode seed that failed before the carry height came from the walls (issue 3): the
    can, carried with its bottom below the walls' top, stalled against the divider between the
    bins until the horizon (other seeds had it knocked out of the hand there or at bin 2's
    quadrant divider). Now: no contact between can and bin while carried, one grasp, success."""
    from guides_pl.envs.factory import default_env_args, make_env

    env = make_env(default_env_args("PickPlaceCan"), camera=None, seed=0)
    expert = get_expert("PickPlaceCan")
    sim = env.env.sim
    bins = {i for i in range(sim.model.nbody) if (sim.model.body_id2name(i) or "").startswith("bin")}
    for seed in (1532486437,):  # 1973794035 (knocked out of the hand) fails the same way before
        env.reset(seed=seed)
        expert.reset(env, seed)
        can = sim.model.body_name2id(expert.obj().root_body)
        phases, hits = [], 0
        for _ in range(expert.horizon):
            env.step(expert.act())
            phases.append(expert.phase)
            if expert.phase == "carry":
                pairs = [(sim.model.geom_bodyid[c.geom1], sim.model.geom_bodyid[c.geom2])
                         for c in sim.data.contact[: sim.data.ncon]]
                hits += any({a, b} & bins and can in (a, b) for a, b in pairs)
            if expert.finished:
                break
        assert expert.finished and env.is_success(), f"seed {seed} failed in phase {expert.phase}"
        assert hits == 0, f"seed {seed}: the can touched a bin on {hits} carry steps"
        assert phases.count("grasp") == expert.style.dwell, f"seed {seed} grasped more than once"
    # wall distances behind the grasp yaw: bin 1 next to the divider between the bins; bin 2
    # next to both of its quadrant dividers (x = 0.1, y = 0.28)
    np.testing.assert_allclose(expert.wall_gaps(np.array([0.1, -0.02, 0.86])), (0.195, 0.015), atol=1e-6)
    np.testing.assert_allclose(expert.wall_gaps(np.array([0.12, 0.30, 0.86])), (0.02, 0.02), atol=1e-6)
