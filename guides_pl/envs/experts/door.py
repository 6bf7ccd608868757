"""Door: grasp the lever handle, turn it down to free the latch, pull the door open on its hinge.

Both the handle turn and the door swing are arcs about a joint axis read from the simulator
(`xanchor` / `xaxis` of `Door_latch_joint` and `Door_hinge`), followed as a chain of waypoints
with the gripper turning along with the part it holds.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from guides_pl.envs.experts.base import GRIPPER_CLOSED, GRIPPER_OPEN, ScriptedExpert, rotvec


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about the unit `axis` by `angle` (Rodrigues)."""
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


class DoorExpert(ScriptedExpert):
    env_names = ("Door",)
    horizon = 300

    def joint_frame(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        jid = self.sim.model.joint_name2id(name)
        return np.array(self.sim.data.xanchor[jid]), np.array(self.sim.data.xaxis[jid])

    def joint_qpos(self, name: str) -> float:
        return float(self.sim.data.qpos[self.sim.model.get_joint_qpos_addr(name)])

    def script(self) -> Iterator[np.ndarray]:
        pivot, latch_axis = self.joint_frame("Door_latch_joint")
        handle_end = self.site_pos("Door_handle")
        bar = handle_end - pivot
        bar[2] = 0.0
        bar_dir = bar / np.linalg.norm(bar)
        # face the door, fingers closing vertically around the bar (a top grasp would drive the
        # Panda hand into the door panel)
        normal = latch_axis if np.dot(latch_axis, handle_end - pivot) > 0 else -latch_axis
        normal[2] = 0.0
        normal /= np.linalg.norm(normal)
        approach = -normal
        # the fingers' sign that needs the smaller wrist turn from the current pose
        grip_rot = min(
            (np.stack([f, np.cross(approach, f), approach], axis=1) for f in (np.array([0.0, 0.0, s]) for s in (1, -1))),
            key=lambda r: np.linalg.norm(rotvec(r @ self.eef_rot().T)),
        )
        grasp = handle_end - bar_dir * float(self.rng.uniform(0.0, 0.02)) * self.variety
        grasp[2] += float(self.rng.uniform(-0.004, 0.004)) * self.variety
        standoff = normal * (self.style.hover + 0.02)
        lift = np.array([0.0, 0.0, float(self.rng.uniform(0.0, 0.04)) * self.variety])

        yield from self.move("approach", grasp + standoff + lift, grip_rot, GRIPPER_OPEN, tol=0.015)
        yield from self.move("approach", grasp + standoff, grip_rot, tol=0.01, precise=True, max_steps=40)
        yield from self.move("reach", grasp, grip_rot, tol=0.006, precise=True, max_steps=80, settle=0.15)
        yield from self.dwell("grasp", GRIPPER_CLOSED, grip_rot)

        # turn the lever: pick the sense of rotation that moves the grasp point down
        rel = self.eef_pos() - pivot
        sign = 1.0 if (axis_rotation(latch_axis, 0.3) @ rel)[2] < (axis_rotation(latch_axis, -0.3) @ rel)[2] else -1.0
        turn = float(self.rng.uniform(1.3, 1.45))  # the bolt clears the frame past ~1.15 rad
        for phi in np.linspace(0.0, turn, 7)[1:]:
            rot = axis_rotation(latch_axis, sign * phi)
            yield from self.move("turn handle", pivot + rot @ rel, rot @ grip_rot, tol=0.01, max_steps=20)

        # pull the door open about its hinge, leading the door's actual angle by `lead`
        hinge, hinge_axis = self.joint_frame("Door_hinge")
        rel = self.eef_pos() - hinge
        start_rot = self.eef_rot()
        theta0 = self.joint_qpos("Door_hinge")
        goal = float(self.rng.uniform(0.33, 0.38))
        lead = float(self.rng.uniform(0.08, 0.14))

        def ahead() -> float:
            return min(self.joint_qpos("Door_hinge") - theta0 + lead, 0.45)

        yield from self.move(
            "pull",
            lambda: hinge + axis_rotation(hinge_axis, ahead()) @ rel,
            lambda: axis_rotation(hinge_axis, ahead()) @ start_rot,
            tol=0.0,
            max_steps=160,
            until=lambda: self.joint_qpos("Door_hinge") > goal,
        )
        yield from self.dwell("release", GRIPPER_OPEN, self.eef_rot())
