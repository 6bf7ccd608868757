"""Pick-and-place family: Lift, Stack, PickPlaceCan.

All three share one routine: approach above the object, descend, grasp, lift (re-trying the
grasp when the object did not come up), then - for Stack and PickPlaceCan - carry above the goal,
place, release and retreat. The goal point is closed-loop: the eef target is corrected every step
by where the held object sits in the hand, so a grasp that slipped still lands on the goal.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from guides_pl.envs.experts.base import GRIPPER_CLOSED, GRIPPER_OPEN, ScriptedExpert, gripper_yaw

if TYPE_CHECKING:
    from robosuite.models.objects import MujocoObject

_UP = np.array([0.0, 0.0, 1.0])


class PickExpert(ScriptedExpert):
    """Grasps one object (picked by `obj()`) from above and lifts it."""

    grasp_attempts = 3
    #: object symmetry about z for choosing the grasp yaw (pi/2: box; 0: round, keep yaw)
    symmetry = np.pi / 2
    #: consecutive steps without a grasp before a carried object counts as dropped (1: at once);
    #: more tolerates the one-step contact flicker of a swinging object
    drop_after = 1

    def obj(self) -> MujocoObject:
        """The object to pick."""
        raise NotImplementedError

    def obj_pos(self) -> np.ndarray:
        return self.body_pos(self.obj().root_body)

    def half_height(self) -> float:
        return float(-self.obj().bottom_offset[2])

    def grasp_offset(self) -> float:
        """Height of the grasp point above the object's centre (m): a little below for boxes."""
        return -min(self.half_height(), 0.03) * float(self.rng.uniform(0.0, 0.3)) * self.variety

    def pick_yaw(self) -> float:
        """Gripper yaw for the next grasp attempt: across a face, or (round objects) about the current one."""
        if self.symmetry:
            return self.grasp_yaw(self.body_yaw(self.obj().root_body), self.symmetry)
        return self.grasp_yaw(0.0, 2 * np.pi) + float(self.rng.uniform(-0.3, 0.3)) * self.variety

    def pick(self, lift_z: float, start: str = "approach", grasp_steps: int | None = None) -> Iterator[np.ndarray]:
        """approach -> descend -> grasp -> lift (to height `lift_z`); sets `self.grasped`, `self.yaw`.

        `start` skips the first attempt's earlier phases (a resumed expert, see `pick_stage`):
        "descend", "grasp" (closing for `grasp_steps` more steps), "lift" (closed: lift and check
        the grasp), "reopen" (open for `grasp_steps` steps, then try again) or "raise" (holding
        the object: lift it to `lift_z`)."""
        self.grasped = False
        for _ in range(self.grasp_attempts):
            self.yaw = self.pick_yaw()
            off = self.jitter(0.004)
            grasp_z = self.grasp_offset()
            hover = self.style.hover

            def above(off: np.ndarray = off, hover: float = hover) -> np.ndarray:
                return self.obj_pos() + off + _UP * (hover + self.half_height())

            def grasp_point(off: np.ndarray = off, dz: float = grasp_z) -> np.ndarray:
                return self.obj_pos() + off + _UP * dz

            if start == "raise":
                self.grasped = True
                top = self.eef_pos()
                top[2] = max(lift_z, top[2])
                yield from self.move("lift", top, self.yaw, tol=0.015, max_steps=80)
                return
            if start == "reopen":
                yield from self.dwell("release", GRIPPER_OPEN, self.yaw, steps=grasp_steps)
                start = "approach"
            if start == "approach":
                yield from self.move("approach", above, self.yaw, GRIPPER_OPEN, tol=0.015, max_steps=120)
            if start in ("approach", "descend"):
                yield from self.move("descend", grasp_point, self.yaw, GRIPPER_OPEN, tol=0.006, precise=True,
                                     max_steps=80, settle=0.15)
            if start in ("approach", "descend", "grasp"):
                yield from self.dwell("grasp", GRIPPER_CLOSED, self.yaw, steps=grasp_steps if start == "grasp" else None)
            self._gripper = GRIPPER_CLOSED
            begin = self.eef_pos()
            yield from self.move("lift", begin + _UP * 0.04, self.yaw, tol=0.01, max_steps=40)
            if self.grasping(self.obj()):
                self.grasped = True
                top = np.array([begin[0], begin[1], max(lift_z, begin[2] + 0.04)])
                yield from self.move("lift", top, self.yaw, tol=0.015, max_steps=80)
                return
            yield from self.dwell("release", GRIPPER_OPEN, self.yaw, steps=6)  # missed: open and retry
            start = "approach"

    # -- resuming -----------------------------------------------------------------------------------
    #: eef-to-object distance (m) within which the hand is at the object (the labeler's `near`)
    at_object = 0.03

    def steps_since_gripper_change(self, closing: bool) -> int:
        """Steps since the gripper began closing (opening), read off its command ramp."""
        ramp = self.gripper_command()
        return int(round(((ramp + 1.0) if closing else (1.0 - ramp)) / self.gripper_speed()))

    def pick_stage(self) -> tuple[str, int | None]:
        """Where in `pick` the current state lies: (start, steps) for `pick(start=..., grasp_steps=...)`.

        Closing (the last gripper action > 0) at the object: "grasp" until the nominal dwell is
        over, then "lift"; holding it: "raise". Opening at the object: "reopen". Open: "descend"
        in the column above the object (at most hover height), else "approach"."""
        closing = self.last_action()[-1] > 0
        eef, obj = self.eef_pos(), self.obj_pos()
        at_object = float(np.linalg.norm(eef - obj)) < self.at_object
        held = self.grasping(self.obj())
        ramp_done = self.gripper_command() >= 1.0 - 1e-9
        if closing and (held or at_object):
            left = self.style.dwell - self.steps_since_gripper_change(closing=True)
            if left > 0 and not ramp_done:
                return "grasp", left
            return ("raise" if held and self.lifted() else "lift"), None
        if not closing and at_object and self.gripper_command() > -1.0 + 1e-9:
            return "reopen", max(0, 6 - self.steps_since_gripper_change(closing=False))
        rel = eef - obj
        # below hover height and roughly over the object: descending (the descend corrects xy too)
        column = np.linalg.norm(rel[:2]) < 0.04 and -0.02 < rel[2] < self.style.hover + self.half_height() + 0.02
        return ("descend" if column else "approach"), None

    def lifted(self) -> bool:
        """Whether the held object is off its support (above where it rests)."""
        return bool(self.obj_pos()[2] > self.rest_z() + 0.01)

    def rest_z(self) -> float:
        """Height of the object's centre when it rests on the table."""
        return float(self.env.env.table_offset[2]) + self.half_height()

    def place(self, goal: np.ndarray, carry_z: float, drop: float, start: str = "carry",
              release_steps: int | None = None) -> Iterator[np.ndarray]:
        """carry -> place -> release -> retreat: put the held object's bottom `drop` m above
        `goal` (x, y, surface z). Returns early, object dropped, when the grasp slips while
        carrying (the caller picks again). `start` ("place", "release" for `release_steps` more
        steps, "retreat") skips the earlier phases (a resumed expert, see `place_stage`)."""
        in_hand = self.eef_pos() - self.obj_pos()  # object's offset in the hand, re-read below

        def over_goal(z: float):
            def f() -> np.ndarray:
                nonlocal in_hand
                if self.grasping(self.obj()):
                    in_hand = self.eef_pos() - self.obj_pos()
                return np.array([goal[0] + in_hand[0], goal[1] + in_hand[1], z])

            return f

        misses = 0  # consecutive checks without a grasp

        def dropped() -> bool:
            nonlocal misses
            misses = 0 if self.grasping(self.obj()) else misses + 1
            return misses >= self.drop_after

        place_z = goal[2] + self.half_height() + drop + in_hand[2]
        if start == "carry":
            yield from self.move("carry", over_goal(carry_z), self.yaw, tol=0.02, max_steps=200, until=dropped)
            yield from self.move("carry", over_goal(carry_z), self.yaw, tol=0.006, max_steps=40, precise=True,
                                 until=dropped)
            if dropped():
                yield from self.dwell("release", GRIPPER_OPEN, self.yaw, steps=4)
                return
        if start in ("carry", "place"):
            yield from self.move("place", over_goal(place_z), self.yaw, tol=0.008, max_steps=100, precise=True,
                                 settle=0.15)
        if start != "retreat":
            yield from self.dwell("release", GRIPPER_OPEN, self.yaw, steps=release_steps if start == "release" else None)
        # slide the fingers off the object slowly before the fast retreat, so it is not dragged along
        yield from self.move("retreat", self.eef_pos() + _UP * 0.03, self.yaw, tol=0.008, max_steps=30,
                             precise=True, speed=0.5)
        top = self.eef_pos()
        top[2] = carry_z
        yield from self.move("retreat", top, self.yaw, tol=0.02, max_steps=60)


    def place_stage(self, goal: np.ndarray, carry_z: float, drop: float) -> tuple[str, int | None] | None:
        """Where in pick-then-`place` the current state lies, once the object is up: ("raise",
        None) holding it below the carry height, ("carry" | "place" | "release" | "retreat",
        release steps left) for `place(start=...)`; None before (see `pick_stage`)."""
        closing = self.last_action()[-1] > 0
        eef, obj = self.eef_pos(), self.obj_pos()
        to_goal = float(np.linalg.norm(obj[:2] - goal[:2]))
        bottom = obj[2] - self.half_height()
        if closing and self.grasping(self.obj()) and self.lifted():
            if to_goal > 0.02:
                return ("raise" if eef[2] < carry_z - 0.03 and to_goal > 0.05 else "carry"), None
            return ("place" if bottom > goal[2] + drop + 0.008 else "release"), None
        if to_goal < 0.03 and not closing and bottom < goal[2] + drop + 0.03:
            if self.gripper_command() > -1.0 + 1e-9 and float(np.linalg.norm(eef - obj)) < self.at_object:
                return "release", max(0, self.style.dwell - self.steps_since_gripper_change(closing=False))
            if eef[2] > obj[2] - 0.01:
                return "retreat", None
        return None

    def resume_pick_place(self, goal: np.ndarray, carry_z: float, drop: float) -> Iterator[np.ndarray]:
        """The current pick-and-place attempt from where the state is; sets `self.grasped`."""
        stage = self.place_stage(goal, carry_z, drop)
        if stage is None or stage[0] == "raise":
            start, steps = self.pick_stage() if stage is None else ("raise", None)
            yield from self.pick(lift_z=carry_z, start=start, grasp_steps=steps)
            if not self.grasped:
                return
            stage = ("carry", None)
        else:
            self.grasped = True
            self.yaw = gripper_yaw(self.eef_rot())
        yield from self.place(goal, carry_z=carry_z, drop=drop, start=stage[0], release_steps=stage[1])


class LiftExpert(PickExpert):
    env_names = ("Lift",)
    horizon = 250

    def obj(self) -> MujocoObject:
        return self.env.env.cube

    def script(self) -> Iterator[np.ndarray]:
        yield from self.pick(lift_z=self.obj_pos()[2] + float(self.rng.uniform(0.12, 0.2)))

    def resume_script(self) -> Iterator[np.ndarray]:
        start, steps = self.pick_stage()
        yield from self.pick(lift_z=self.rest_z() + 0.16, start=start, grasp_steps=steps)  # 0.16: the mean lift


class StackExpert(PickExpert):
    """Put cubeA (red, small) on cubeB (green)."""

    env_names = ("Stack", "StackNarrow")
    horizon = 400

    def obj(self) -> MujocoObject:
        return self.env.env.cubeA

    def script(self) -> Iterator[np.ndarray]:
        cube_b = self.env.env.cubeB
        for _ in range(3):
            b = self.body_pos(cube_b.root_body)
            b_top = b[2] - cube_b.bottom_offset[2]
            carry_z = b_top + self.style.hover + 0.04
            yield from self.pick(lift_z=carry_z)
            if not self.grasped:
                return
            b = self.body_pos(cube_b.root_body)
            goal = np.array([b[0], b[1], b_top]) + self.jitter(0.003)
            yield from self.place(goal, carry_z=carry_z, drop=0.004)
            if self.env.is_success():
                return

    def resume_script(self) -> Iterator[np.ndarray]:
        cube_b = self.env.env.cubeB
        b = self.body_pos(cube_b.root_body)
        b_top = b[2] - cube_b.bottom_offset[2]
        yield from self.resume_pick_place(np.array([b[0], b[1], b_top]), b_top + self.style.hover + 0.04, 0.004)
        if self.grasped and not self.env.is_success():
            yield from self.script()


class PickPlaceCanExpert(PickExpert):
    """Move the can from the left bin into its quadrant of the right bin.

    The bins' walls and bin 2's dividers stand 8 cm above their floors; a can carried with its
    bottom below their top is knocked out of the hand, so the carry height is derived from the
    walls, not from the floor. A can next to a wall is grasped with the fingers closing along the
    wall, so neither finger lands on it.
    """

    env_names = ("PickPlaceCan", "PickPlaceCanNarrow")
    horizon = 400
    symmetry = 0.0  # a can is round: any yaw grasps it
    drop_after = 4
    #: a wall closer than this to the can's axis (m) turns the fingers parallel to it
    wall_margin = 0.07

    def obj(self) -> MujocoObject:
        env = self.env.env
        return env.objects[env.object_id]

    def grasp_offset(self) -> float:
        # at the can's middle (its body frame, 4 cm below its top): grasped 2-3 cm below the top,
        # the can swung in the hand while carried and once stayed stuck in the opened fingers
        return float(self.rng.uniform(-0.005, 0.005))

    def wall_top(self) -> float:
        """Height of the highest bin wall or divider top (m)."""
        m, d = self.sim.model, self.sim.data
        tops = [d.geom_xpos[g][2] + m.geom_size[g][2] for g in range(m.ngeom)
                if (m.body_id2name(m.geom_bodyid[g]) or "").startswith("bin") and m.geom_contype[g]]
        return float(max(tops))

    def wall_gaps(self, pos: np.ndarray) -> tuple[float, float]:
        """Distances (m) from `pos` to the nearest wall of constant x and of constant y of its bin
        (bin 2's dividers included)."""
        env = self.env.env
        in_bin2 = pos[1] > (env.bin1_pos[1] + env.bin2_pos[1]) / 2
        centre = env.bin2_pos if in_bin2 else env.bin1_pos
        half = np.asarray(env.bin_size[:2]) / 2
        gaps = []
        for axis in (0, 1):
            walls = [centre[axis] - half[axis], centre[axis] + half[axis]] + ([centre[axis]] if in_bin2 else [])
            gaps.append(min(abs(pos[axis] - w) for w in walls))
        return gaps[0], gaps[1]

    def pick_yaw(self) -> float:
        yaw = super().pick_yaw()
        gap_x, gap_y = self.wall_gaps(self.obj_pos())
        if min(gap_x, gap_y) > self.wall_margin:
            return yaw
        # yaw 0 closes the fingers along world y: parallel to a wall of constant x
        return self.grasp_yaw(0.0 if gap_x < gap_y else np.pi / 2, np.pi)

    def goal(self) -> np.ndarray:
        """A point in the can's quadrant of bin 2, on the side near the robot (the far corner is
        at the edge of the Panda's reach at carry height)."""
        env = self.env.env
        x_low = env.target_bin_placements[env.object_id][0] - env.bin_size[0] / 4
        y_low = env.target_bin_placements[env.object_id][1] - env.bin_size[1] / 4
        return np.array([x_low + 0.06, y_low + 0.065, env.bin2_pos[2]]) + self.jitter(0.015)

    def wait_settled(self, max_steps: int = 30) -> Iterator[np.ndarray]:
        """Hold still, gripper open, until the can stops moving: a dropped or released can is
        only in (or out of) its quadrant once it has landed."""
        hold, prev, still = self.eef_pos(), self.obj_pos(), 0
        for _ in range(max_steps):
            if still >= 3:
                return
            yield self._pose_action(hold, self.yaw, GRIPPER_OPEN, precise=True)
            pos = self.obj_pos()
            still = still + 1 if np.linalg.norm(pos - prev) < 5e-4 else 0
            prev = pos

    def script(self) -> Iterator[np.ndarray]:
        carry_z = self.wall_top() + self.half_height() + float(self.rng.uniform(0.04, 0.08))
        for _ in range(3):
            yield from self.pick(lift_z=carry_z)
            if not self.grasped:
                return
            goal = self.goal()
            yield from self.place(goal, carry_z=carry_z, drop=float(self.rng.uniform(0.02, 0.05)))
            yield from self.wait_settled()
            if self.env.is_success():
                return

    def rest_z(self) -> float:
        return float(self.env.env.bin1_pos[2]) + self.half_height()

    def resume_script(self) -> Iterator[np.ndarray]:
        carry_z = self.wall_top() + self.half_height() + 0.06  # the mean carry clearance
        yield from self.resume_pick_place(self.goal(), carry_z, 0.035)  # the mean drop
        if self.grasped:
            yield from self.wait_settled()
            if not self.env.is_success():
                yield from self.script()
