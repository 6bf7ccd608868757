"""NutAssemblySquare: pick the square nut by its handle and drop it over the square peg.

The multi-stage task of the set: approach, descend, grasp the handle, lift clear of the peg,
turn the nut square to the peg while carrying it over, lower it down the peg, release, retreat.
Alignment is closed-loop on the nut's measured pose, so a nut that swung in the grasp still goes
on.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from guides_pl.envs.experts.base import GRIPPER_CLOSED, GRIPPER_OPEN, ScriptedExpert, wrap_angle

if TYPE_CHECKING:
    from robosuite.models.objects import MujocoObject


class NutAssemblySquareExpert(ScriptedExpert):
    env_names = ("NutAssemblySquare",)
    horizon = 500
    nut_name = "SquareNut"
    peg_body = "peg1"

    def nut(self) -> MujocoObject:
        env = self.env.env
        return env.nuts[env.nut_to_id[self.nut_name.replace("Nut", "").lower()]]

    def nut_center(self) -> np.ndarray:
        return self.site_pos(f"{self.nut_name}_center_site")

    def nut_yaw(self) -> float:
        return self.body_yaw(self.nut().root_body)

    def square_turn(self, grip_yaw: float) -> float:
        """The gripper turn that squares the nut to the peg with the handle not pointing away from
        the robot (+x: out of the Panda's reach over the peg), the smallest such turn that keeps
        the wrist within +-2 rad of its start."""
        nut_yaw = self.nut_yaw()
        base = wrap_angle(-nut_yaw, np.pi / 2)
        turns = [base + m * np.pi / 2 for m in range(-3, 4)]
        ok = [d for d in turns if np.cos(nut_yaw + d) < 0.5 and abs(grip_yaw + d) <= 2.0]
        return min(ok or turns, key=abs)

    def script(self) -> Iterator[np.ndarray]:
        env = self.env.env
        peg = self.body_pos(self.peg_body)
        model = self.sim.model
        peg_top = peg[2] + float(model.geom_size[model.body_geomadr[model.body_name2id(self.peg_body)]][2])
        table_z = float(env.table_offset[2])
        carry_z = peg_top + float(self.rng.uniform(0.08, 0.12))
        handle = f"{self.nut_name}_handle_site"

        for _ in range(3):
            # fingers close across the handle (the nut's local y): gripper yaw = nut yaw (mod pi)
            yaw = self.grasp_yaw(self.nut_yaw(), np.pi)
            off = self.jitter(0.003)
            hover = self.style.hover
            def above(off: np.ndarray = off, hover: float = hover) -> np.ndarray:
                return self.site_pos(handle) + off + [0.0, 0.0, hover]

            def on_handle(off: np.ndarray = off) -> np.ndarray:
                return self.site_pos(handle) + off - [0.0, 0.0, 0.005]

            yield from self.move("approach", above, yaw, GRIPPER_OPEN, tol=0.012, max_steps=120)
            yield from self.move("descend", on_handle, yaw, tol=0.005, precise=True, max_steps=80, settle=0.15)
            yield from self.dwell("grasp", GRIPPER_CLOSED, yaw)
            start = self.eef_pos()
            yield from self.move("lift", start + [0, 0, 0.04], yaw, tol=0.01, max_steps=40)
            if self.grasping(self.nut()):
                break
            yield from self.dwell("release", GRIPPER_OPEN, yaw, steps=6)
        else:
            return

        # lift clear of the peg, then turn the nut square to the peg on the way over
        lifted = self.eef_pos()
        lifted[2] = carry_z
        yield from self.move("lift", lifted, yaw, tol=0.015, max_steps=80)
        yaw = yaw + self.square_turn(yaw)
        goal_xy = peg[:2] + self.jitter(0.0015)[:2]

        def over_peg(z: float):
            def f() -> np.ndarray:
                in_hand = self.eef_pos() - self.nut_center()
                return np.array([goal_xy[0] + in_hand[0], goal_xy[1] + in_hand[1], z + in_hand[2]])

            return f

        yield from self.move("carry", over_peg(carry_z), yaw, tol=0.02, max_steps=200)
        yield from self.move("carry", over_peg(peg_top + 0.03), yaw, tol=0.004, max_steps=60, precise=True)
        yield from self.move("place", over_peg(table_z + float(self.rng.uniform(0.02, 0.035))), yaw, tol=0.006,
                             max_steps=100, precise=True, speed=0.6)
        yield from self.dwell("release", GRIPPER_OPEN, yaw)
        top = self.eef_pos()  # lift straight up and off the handle
        top[2] = carry_z
        yield from self.move("retreat", top, yaw, tol=0.02, max_steps=60)
