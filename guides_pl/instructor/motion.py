"""Motion deltas δM^t of the end-effector in the world frame (paper, Methods, Instructor stage 1).

δM^t = [T(t+1) − T(t), R(t+1) ⊖ R(t)]: a translation delta and a *proper* rotation delta, the
relative rotation R(t+1) R(t)^T written as an axis-angle vector (world frame), never a raw
difference of quaternions (q and −q are the same rotation; their difference is meaningless).
The gripper change is the change of finger opening. Everything is vectorized over a demo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class MotionDeltas:
    """Per-step motion of one demo.

    Attributes:
        dpos: (N, 3) translation T(t+1) − T(t) of the EEF in the world frame, metres.
        drot: (N, 3) axis-angle of R(t+1) R(t)^T (world frame), radians; |drot| is the angle.
        dgripper: (N,) change of finger opening (width(t+1) − width(t)), metres; < 0 closes.
        gripper_width: (N,) finger opening at step t, metres.
    """

    dpos: np.ndarray
    drot: np.ndarray
    dgripper: np.ndarray
    gripper_width: np.ndarray

    def __len__(self) -> int:
        return int(self.dpos.shape[0])

    def smoothed(self, window: int) -> MotionDeltas:
        """Forward-looking moving average over `window` steps ([t, t+window), clipped at the end).

        The label at t describes what the expert does *next*, so the window looks ahead."""
        return MotionDeltas(
            dpos=forward_mean(self.dpos, window),
            drot=forward_mean(self.drot, window),
            dgripper=forward_mean(self.dgripper, window),
            gripper_width=self.gripper_width,
        )

    def describe(self, t: int) -> str:
        """δM^t as text, for the stage-1 labeling prompt."""
        dx, dy, dz = (float(v) for v in self.dpos[t])
        rx, ry, rz = (float(v) for v in self.drot[t])
        angle = float(np.linalg.norm(self.drot[t]))
        dg = float(self.dgripper[t])
        grip = "closing" if dg < -1e-4 else "opening" if dg > 1e-4 else "unchanged"
        return (
            f"translation (m) dx {dx:+.4f}, dy {dy:+.4f}, dz {dz:+.4f}; "
            f"rotation axis-angle (rad) {rx:+.4f}, {ry:+.4f}, {rz:+.4f} (angle {angle:.4f}); "
            f"gripper {grip} ({dg:+.4f} m)"
        )


def forward_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of x[t : t + window] for every t along axis 0 (shorter windows at the end).

    Args:
        x: (N, ...) array.
        window: number of steps, >= 1.
    """
    if window <= 1 or len(x) == 0:
        return np.asarray(x, dtype=np.float64).copy()
    x = np.asarray(x, dtype=np.float64)
    csum = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)], axis=0)
    n = len(x)
    start = np.arange(n)
    end = np.minimum(start + window, n)
    counts = (end - start).reshape(-1, *([1] * (x.ndim - 1)))
    return (csum[end] - csum[start]) / counts


def gripper_width(gripper_qpos: np.ndarray) -> np.ndarray:
    """Finger opening from robosuite's `robot0_gripper_qpos` (N, 2): the two fingers move in
    opposite directions (Panda: ≈ +0.04 / −0.04 when open), so the width is their separation."""
    g = np.asarray(gripper_qpos, dtype=np.float64)
    if g.ndim == 1:
        g = g[:, None]
    if g.shape[1] >= 2:
        return np.abs(g[:, 0] - g[:, 1])
    return np.abs(g[:, 0])


def rotation_deltas(quat_xyzw: np.ndarray, next_quat_xyzw: np.ndarray) -> np.ndarray:
    """Axis-angle of R(t+1) R(t)^T for quaternions in robosuite's (x, y, z, w) order.

    Args:
        quat_xyzw: (N, 4) orientation at t.
        next_quat_xyzw: (N, 4) orientation at t + 1.

    Returns:
        (N, 3) rotation vectors in the world frame, angle in [0, π].
    """
    r_t = Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64))  # scipy is scalar-last (xyzw)
    r_next = Rotation.from_quat(np.asarray(next_quat_xyzw, dtype=np.float64))
    return (r_next * r_t.inv()).as_rotvec()


def motion_deltas(
    eef_pos: np.ndarray,
    eef_quat: np.ndarray,
    gripper_qpos: np.ndarray,
    next_eef_pos: np.ndarray | None = None,
    next_eef_quat: np.ndarray | None = None,
    next_gripper_qpos: np.ndarray | None = None,
) -> MotionDeltas:
    """δM^t for every step of a demo.

    Args:
        eef_pos: (N, 3) `robot0_eef_pos`.
        eef_quat: (N, 4) `robot0_eef_quat`, (x, y, z, w).
        gripper_qpos: (N, 2) `robot0_gripper_qpos`.
        next_eef_pos, next_eef_quat, next_gripper_qpos: the same keys from `next_obs` (N, ·). When
            given, step t uses next_obs[t] as its t + 1 (so the last step has a real delta);
            otherwise obs[t + 1], and the last step repeats the previous delta.

    Returns:
        MotionDeltas with arrays of length N.
    """
    pos = np.asarray(eef_pos, dtype=np.float64)
    quat = np.asarray(eef_quat, dtype=np.float64)
    width = gripper_width(gripper_qpos)
    n = len(pos)
    if n == 0:
        z3 = np.zeros((0, 3))
        return MotionDeltas(z3, z3.copy(), np.zeros(0), np.zeros(0))
    if next_eef_pos is not None and next_eef_quat is not None and next_gripper_qpos is not None:
        npos = np.asarray(next_eef_pos, dtype=np.float64)
        nquat = np.asarray(next_eef_quat, dtype=np.float64)
        nwidth = gripper_width(next_gripper_qpos)
    else:
        # obs[t + 1]; the last step has no successor, so it copies the step before it.
        last = max(n - 2, 0) if n > 1 else 0
        idx = np.concatenate([np.arange(1, n), [n - 1]])
        npos, nquat, nwidth = pos[idx].copy(), quat[idx].copy(), width[idx].copy()
        if n > 1:
            npos[-1] = pos[-1] + (pos[last + 1] - pos[last])
            nquat[-1] = (Rotation.from_quat(quat[last + 1]) * Rotation.from_quat(quat[last]).inv()
                         * Rotation.from_quat(quat[-1])).as_quat()
            nwidth[-1] = width[-1] + (width[last + 1] - width[last])
    return MotionDeltas(
        dpos=npos - pos,
        drot=rotation_deltas(quat, nquat),
        dgripper=nwidth - width,
        gripper_width=width,
    )
