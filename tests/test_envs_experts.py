"""Scripted experts: controller geometry, and each expert solving its task in robosuite."""

from __future__ import annotations

import numpy as np
import pytest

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
    assert set(EXPERTS) == {"Lift", "Stack", "PickPlaceCan", "Door", "NutAssemblySquare"}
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
    }[task]
    for _, ep in iter_attempts(task, seed=0, n_attempts=2, record=False):
        assert ep.success, f"{task} failed on episode seed {ep.seed}"
        firsts = [ep.phases.index(p) for p in expected]
        assert firsts == sorted(firsts), ep.phases
