"""Motion deltas δM^t: proper rotation deltas (xyzw quaternions), translations, gripper change."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from guides_pl.instructor.motion import forward_mean, gripper_width, motion_deltas, rotation_deltas


def test_rotation_delta_is_relative_rotation_in_world_frame() -> None:
    rng = np.random.default_rng(0)
    r0 = Rotation.random(50, random_state=1)
    step = Rotation.from_rotvec(rng.normal(0, 0.1, (50, 3)))
    r1 = step * r0
    drot = rotation_deltas(r0.as_quat(), r1.as_quat())  # scipy's as_quat is xyzw, like robosuite
    np.testing.assert_allclose(drot, step.as_rotvec(), atol=1e-9)


def test_rotation_delta_ignores_quaternion_sign() -> None:
    q = Rotation.from_euler("z", 30, degrees=True).as_quat()
    drot = rotation_deltas(q[None], -q[None])  # -q is the same orientation
    np.testing.assert_allclose(drot, 0.0, atol=1e-9)
    # a naive quaternion subtraction would call this a huge motion
    assert np.linalg.norm(q - (-q)) > 1.0


def test_rotation_delta_uses_xyzw_order() -> None:
    # 90 deg about world z, written xyzw: (0, 0, sin45, cos45)
    q0 = np.array([[0.0, 0.0, 0.0, 1.0]])
    q1 = np.array([[0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]])
    np.testing.assert_allclose(rotation_deltas(q0, q1), [[0, 0, np.pi / 2]], atol=1e-9)


def test_motion_deltas_vectorized_with_and_without_next_obs() -> None:
    n = 6
    pos = np.cumsum(np.tile([0.01, 0.0, -0.02], (n, 1)), axis=0)
    quat = Rotation.from_euler("z", (np.arange(n) * 5.0)[:, None], degrees=True).as_quat()
    grip = np.stack([np.linspace(0.04, 0.01, n), -np.linspace(0.04, 0.01, n)], axis=1)
    m = motion_deltas(pos, quat, grip)
    assert m.dpos.shape == (n, 3) and m.drot.shape == (n, 3) and m.dgripper.shape == (n,)
    np.testing.assert_allclose(m.dpos, np.tile([0.01, 0.0, -0.02], (n, 1)), atol=1e-12)
    np.testing.assert_allclose(m.drot[:, 2], np.deg2rad(5), atol=1e-9)
    np.testing.assert_allclose(m.dgripper, 2 * (0.01 - 0.04) / (n - 1), atol=1e-12)
    # with next_obs the last step uses the real successor
    nxt_pos = np.vstack([pos[1:], pos[-1] + [0.0, 0.0, 0.05]])
    m2 = motion_deltas(pos, quat, grip, nxt_pos, np.vstack([quat[1:], quat[-1:]]), np.vstack([grip[1:], grip[-1:]]))
    np.testing.assert_allclose(m2.dpos[-1], [0.0, 0.0, 0.05])
    np.testing.assert_allclose(m2.drot[-1], 0.0, atol=1e-9)


def test_forward_mean_and_width() -> None:
    x = np.arange(5, dtype=float)[:, None]
    np.testing.assert_allclose(forward_mean(x, 2)[:, 0], [0.5, 1.5, 2.5, 3.5, 4.0])
    np.testing.assert_allclose(gripper_width(np.array([[0.04, -0.04]])), [0.08])


def test_describe_mentions_every_component() -> None:
    m = motion_deltas(np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)), np.tile([0.04, -0.04], (2, 1)))
    text = m.describe(0)
    assert "dx" in text and "axis-angle" in text and "gripper unchanged" in text
