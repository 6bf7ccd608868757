"""Scripted experts: waypoint controllers that emit robosuite OSC_POSE delta actions.

An expert reads object poses straight from the simulator and moves the end effector through
named phases (approach, descend, grasp, lift, carry, place, release, retreat). Each phase is a
straight-line move towards a waypoint under a P controller with a speed cap and an acceleration
limit, so the end-effector speed ramps up and down like a human's and phases are separated by
slow-downs the kinematic instruction labeler can find.

Variety: every episode draws a :class:`Style` (speed, gain, hover height, dwell times, noise) and
per-waypoint offsets from the expert's own RNG, seeded from the episode seed, so demos of one
seed are identical and demos of different seeds differ in timing and path, not only in the
initial object poses.

Resuming: `expert.resume(env)` takes over from whatever state the simulator is in (a policy's
rollout, the middle of a demo): the expert re-derives its phase from the state (gripper command
ramp, grasp contacts, where the hand is relative to the object) and runs the rest of its script
from there (`resume_script`). The expert oracle (`guides_pl.guidance.oracle`) uses this to ask
"what would the expert do next from here?" at every rollout step.

Actions are 7-D: `[dx, dy, dz, drx, dry, drz, gripper]` in [-1, 1]; robosuite scales the first
three by 0.05 m and the rotation by 0.5 rad (BASIC controller's `output_max`), gripper -1 = open.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from guides_pl.envs.factory import RobosuiteEnv

POS_SCALE = 0.05  # m per unit action (OSC output_max)
ROT_SCALE = 0.5  # rad per unit action
GRIPPER_OPEN = -1.0
GRIPPER_CLOSED = 1.0

# eef orientation pointing straight down, fingers opening along world y (Panda, robosuite 1.5):
# columns are the eef frame's x (finger axis), y, z (approach) axes in the world frame.
DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

Target = Callable[[], np.ndarray]
Orientation = float | np.ndarray | Callable[[], float | np.ndarray]


def rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def down_rotation(yaw: float) -> np.ndarray:
    """Gripper pointing down, turned by `yaw` about world z (yaw 0: fingers close along world y)."""
    return rot_z(yaw) @ DOWN


def gripper_yaw(rot: np.ndarray) -> float:
    """Yaw of a (roughly) downward gripper: the inverse of `down_rotation` for its finger axis."""
    x_axis = rot[:, 0]
    return float(np.arctan2(-x_axis[0], x_axis[1]))


def yaw_from_quat_xyzw(quat: np.ndarray) -> float:
    x, y, z, w = quat
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def wrap_angle(a: float, period: float = 2 * np.pi) -> float:
    """Wrap `a` into [-period/2, period/2)."""
    return float((a + period / 2) % period - period / 2)


def rotvec(rot: np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) of a rotation matrix."""
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-9:  # angle ~ pi: take the axis from the symmetric part
        w, v = np.linalg.eigh((rot + rot.T) / 2.0)
        return v[:, np.argmax(w)] * angle
    return axis / norm * angle


@dataclass(frozen=True)
class Style:
    """Per-episode motion style: the source of variety between demos.

    Attributes:
        speed: cap on the translational action norm (1.0 is ~0.25 m/s at 20 Hz).
        gain: P gain, action units per `POS_SCALE` metres of error.
        accel: cap on the per-step change of the translational action (smooth ramps).
        noise: std of the Ornstein-Uhlenbeck noise on translational actions (action units).
        hover: clearance above objects while approaching and carrying (m).
        dwell: steps spent closing / opening the gripper.
    """

    speed: float
    gain: float
    accel: float
    noise: float
    hover: float
    dwell: int

    @classmethod
    def sample(cls, rng: np.random.Generator, variety: float = 1.0) -> Style:
        """Draw a style; `variety=0` gives the nominal expert (no noise, mid-range values)."""

        def u(lo: float, hi: float) -> float:
            mid = (lo + hi) / 2
            return float(mid + variety * (rng.uniform(lo, hi) - mid))

        return cls(
            speed=u(0.55, 1.0),
            gain=u(2.5, 4.0),
            accel=u(0.12, 0.25),
            noise=0.12 * variety * float(rng.uniform(0.3, 1.0)),
            hover=u(0.07, 0.13),
            dwell=int(round(u(6, 12))),
        )


class ScriptedExpert(ABC):
    """Base of the task experts: a generator script of phases driving a pose controller.

    Use: `expert.reset(env, seed)` after `env.reset(...)`, then `action = expert.act()` every
    step; `expert.phase` names the phase that produced the last action, `expert.finished` is
    True once the script has run out (the expert then holds still).
    """

    #: robosuite env names this expert solves
    env_names: tuple[str, ...] = ()
    #: default horizon (steps) for collection
    horizon: int = 400

    def __init__(self, variety: float = 1.0) -> None:
        self.variety = variety
        self.phase = "idle"
        self.finished = False

    # -- lifecycle ------------------------------------------------------------------------------
    def reset(self, env: RobosuiteEnv, seed: int) -> None:
        self.env = env
        self.sim = env.env.sim
        self.rng = np.random.default_rng([int(seed), 0x5EED])
        self.style = Style.sample(self.rng, self.variety)
        self._noise = np.zeros(3)
        self._prev = np.zeros(3)
        self._gripper = GRIPPER_OPEN
        self.phase = "idle"
        self.finished = False
        self._hold_yaw = gripper_yaw(self.eef_rot())
        self._script = self.script()

    def act(self) -> np.ndarray:
        """Next action (7,) in [-1, 1]."""
        try:
            return next(self._script)
        except StopIteration:
            self.finished = True
            self.phase = "done"
            return self._pose_action(self.eef_pos(), self._hold_yaw, self._gripper, precise=True)

    @abstractmethod
    def script(self) -> Iterator[np.ndarray]:
        """Yield one action per step; set `self.phase` through `move` / `dwell`."""

    def resume(self, env: RobosuiteEnv, seed: int = 0) -> None:
        """Take over mid-episode from the simulator's current state: like `reset`, but the script
        starts at the phase the state implies (`resume_script`), the acceleration limiter starts
        from the last applied action, and the gripper command from the gripper's ramp."""
        self.reset(env, seed)
        last = self.last_action()
        self._prev = np.clip(last[:3], -1.0, 1.0)
        self._gripper = GRIPPER_CLOSED if last[-1] > 0 else GRIPPER_OPEN
        self._script = self.resume_script()

    def resume_script(self) -> Iterator[np.ndarray]:
        """The rest of `script` from the current state (see `resume`)."""
        raise NotImplementedError(f"{type(self).__name__} cannot resume from a state yet (no expert oracle for "
                                  f"{', '.join(self.env_names)})")

    # -- simulator reads --------------------------------------------------------------------------
    def eef_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.env.env.robots[0].eef_site_id["right"]])

    def eef_rot(self) -> np.ndarray:
        return np.array(self.sim.data.site_xmat[self.env.env.robots[0].eef_site_id["right"]]).reshape(3, 3)

    def last_action(self) -> np.ndarray:
        """The action (7,) robosuite applied at the last step (zeros before the first)."""
        return np.array(self.env.env.robots[0].recent_actions.current, dtype=np.float64)

    def gripper_command(self) -> float:
        """Where the gripper's command ramp stands: -1 open ... +1 closed. robosuite's Panda gripper
        moves its command by `speed` (0.2) per step towards the sign of the action, so the ramp
        says how many steps ago the gripper began closing or opening."""
        ramp = np.asarray(self.env.env.robots[0].gripper["right"].current_action, dtype=np.float64).reshape(-1)
        return float(ramp[-1])

    def gripper_speed(self) -> float:
        """Change of the command ramp per step."""
        return float(getattr(self.env.env.robots[0].gripper["right"], "speed", 0.2))

    def body_pos(self, name: str) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.sim.model.body_name2id(name)])

    def body_yaw(self, name: str) -> float:
        w, x, y, z = self.sim.data.body_xquat[self.sim.model.body_name2id(name)]
        return yaw_from_quat_xyzw(np.array([x, y, z, w]))

    def site_pos(self, name: str) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.sim.model.site_name2id(name)])

    def grasp_yaw(self, object_yaw: float, symmetry: float = np.pi / 2) -> float:
        """Gripper yaw closing across an object face, the one nearest the current yaw."""
        current = gripper_yaw(self.eef_rot())
        return current + wrap_angle(object_yaw - current, symmetry)

    # -- control ----------------------------------------------------------------------------------
    def _pose_action(self, target: np.ndarray, yaw: float | np.ndarray, gripper: float, precise: bool,
                     speed: float = 1.0) -> np.ndarray:
        s = self.style
        err = target - self.eef_pos()
        a = s.gain * err / POS_SCALE
        cap = s.speed * speed * (0.6 if precise else 1.0)
        norm = np.linalg.norm(a)
        if norm > cap:  # clip the norm, not per axis: straight-line motion
            a *= cap / norm
        a = self._prev + np.clip(a - self._prev, -s.accel, s.accel)
        self._prev = a
        # OU noise: temporally correlated, so it bends the path instead of jittering it
        self._noise = 0.8 * self._noise + np.sqrt(1 - 0.8**2) * self.rng.normal(0.0, s.noise, 3)
        a = a + self._noise * (0.25 if precise else 1.0)
        goal_rot = yaw if isinstance(yaw, np.ndarray) else down_rotation(yaw)
        rot_err = rotvec(goal_rot @ self.eef_rot().T)
        r = 2.0 * rot_err / ROT_SCALE
        rnorm = np.linalg.norm(r)
        if rnorm > 0.5:  # large turns slowly: OSC swings the eef site about when rotating fast
            r *= 0.5 / rnorm
        self._hold_yaw = yaw
        return np.concatenate([np.clip(a, -1.0, 1.0), r, [gripper]])

    def move(self, phase: str, target: Target | np.ndarray, yaw: Orientation,
             gripper: float | None = None, tol: float = 0.01, max_steps: int = 150,
             precise: bool = False, speed: float = 1.0, settle: float = 0.0,
             until: Callable[[], bool] | None = None) -> Iterator[np.ndarray]:
        """Move the eef to `target` (a point or a callable re-read every step, e.g. a moving
        object), turning to `yaw` (a downward gripper's yaw, or a rotation matrix; either may be
        a callable); ends when within `tol` m (and, with `settle`, once the
        commanded action norm is below `settle`), once `until()` holds, or after `max_steps`."""
        self.phase = phase
        if gripper is not None:
            self._gripper = gripper
        recent: list[np.ndarray] = []
        for _ in range(max_steps):
            tgt = target() if callable(target) else target
            y = yaw() if callable(yaw) else yaw
            pos = self.eef_pos()
            if until is not None and until():
                return
            if np.linalg.norm(tgt - pos) < tol and (not settle or np.linalg.norm(self._prev) < settle):
                return
            recent = [*recent[-7:], pos]
            if precise and len(recent) == 8 and np.linalg.norm(recent[-1] - recent[0]) < 0.002:
                return  # blocked by contact (object, table): this is as close as it gets
            yield self._pose_action(tgt, y, self._gripper, precise, speed)

    def dwell(self, phase: str, gripper: float, yaw: float | np.ndarray, steps: int | None = None,
              target: np.ndarray | None = None) -> Iterator[np.ndarray]:
        """Hold the pose (at `target`, default: where the eef is now) while the gripper acts."""
        self.phase = phase
        self._gripper = gripper
        hold = self.eef_pos() if target is None else target
        for _ in range(self.style.dwell if steps is None else steps):
            yield self._pose_action(hold, yaw, gripper, precise=True)

    def jitter(self, scale: float) -> np.ndarray:
        """A per-waypoint xy offset (3,), uniform in ±scale·variety (z = 0)."""
        return np.array([*self.rng.uniform(-scale, scale, 2) * self.variety, 0.0])

    def grasping(self, geoms: list[str]) -> bool:
        """Whether both fingers' pads touch any of `geoms` (robosuite's grasp check)."""
        gripper = self.env.env.robots[0].gripper["right"]
        return bool(self.env.env._check_grasp(gripper=gripper, object_geoms=geoms))
