"""Stage-1 labelers: per-step ground-truth instructions from expert motion.

Two labelers share one interface (`Labeler.label_demo(demo) -> list[ParsedInstruction]`):
`KinematicLabeler` (here; deterministic, offline) and `VLMLabeler` (`vlm_labeler.py`). Both
produce the seed's two-part format, "Condition: ..." / "Next Action: ...".

The kinematic labeler reads δM^t smoothed over a short look-ahead window, the finger opening and
its change, and the object-relative state (object position from the `object` obs), and names the
manipulation phase. Every Next Action starts with its phase verb, so `action_verb` recovers it.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass

import numpy as np

from guides_pl.data import schema
from guides_pl.data.tasks import parent_task
from guides_pl.instructor.demo_io import DemoSteps
from guides_pl.instructor.parser import ParsedInstruction
from guides_pl.instructor.prompt import format_answer

# The phase vocabulary (first word of every kinematic Next Action).
ACTION_VERBS = (
    "approach", "align", "descend", "grasp", "lift", "carry", "place", "release",
    "push", "pull", "retreat", "hold",
)
# Words other labelers (a VLM) use for the same phases.
_SYNONYMS = {
    "move": "approach", "reach": "approach", "go": "approach", "navigate": "approach",
    "position": "align", "adjust": "align", "rotate": "align", "orient": "align", "center": "align",
    "lower": "descend", "down": "descend",
    "close": "grasp", "grab": "grasp", "pick": "grasp", "secure": "grasp", "clamp": "grasp",
    "raise": "lift", "elevate": "lift",
    "transport": "carry", "bring": "carry",
    "put": "place", "set": "place", "drop": "release", "open": "release", "let": "release",
    "turn": "pull", "swing": "pull",
    "withdraw": "retreat", "back": "retreat",
    "stop": "hold", "wait": "hold", "stay": "hold", "keep": "hold", "maintain": "hold", "pause": "hold",
}


def action_verb(next_action: str) -> str | None:
    """The phase verb of a Next Action ("Lift the cube." → "lift"), or None.

    The first known verb or synonym in the sentence wins, so free-form VLM text maps too."""
    for word in re.findall(r"[a-z]+", next_action.lower()):
        if word in ACTION_VERBS:
            return word
        if word in _SYNONYMS:
            return _SYNONYMS[word]
    return None


@dataclass(frozen=True)
class ObjectSpec:
    """Where the manipulated object's position sits in the `object` obs, and what to call it."""

    name: str
    pos_slice: tuple[int, int] = (0, 3)  # [start, stop) in the `object` obs
    target: str = "the target"
    articulated: bool = False  # Door: pulled/pushed instead of lifted
    anchor_slice: tuple[int, int] | None = None  # Door: door body position; pulling moves away from it


# robosuite 1.5 object-state layouts, in sensor registration order: Lift/Stack start with the
# object pos; PickPlace*/NutAssembly* register [obj_to_eef_pos, obj_to_eef_quat, obj_pos,
# obj_quat]; Door [door_pos, handle_pos, hinge_qpos, ...].
OBJECT_SPECS: dict[str, ObjectSpec] = {
    "Lift": ObjectSpec("cube"),
    "Stack": ObjectSpec("red cube", target="the green cube"),
    "PickPlaceCan": ObjectSpec("can", pos_slice=(7, 10), target="its bin"),
    "PickPlaceMilk": ObjectSpec("milk carton", pos_slice=(7, 10), target="its bin"),
    "PickPlaceBread": ObjectSpec("bread", pos_slice=(7, 10), target="its bin"),
    "PickPlaceCereal": ObjectSpec("cereal box", pos_slice=(7, 10), target="its bin"),
    "NutAssemblySquare": ObjectSpec("square nut", pos_slice=(7, 10), target="the square peg"),
    "NutAssemblyRound": ObjectSpec("round nut", pos_slice=(7, 10), target="the round peg"),
    "Door": ObjectSpec(
        "door handle", pos_slice=(3, 6), target="the open position", articulated=True, anchor_slice=(0, 3)
    ),
}


def object_spec(env_name: str) -> ObjectSpec:
    """The task metadata of `env_name` (variants such as PickPlaceCanNarrow read as their parent)."""
    return OBJECT_SPECS.get(parent_task(env_name), ObjectSpec("object"))


class Labeler(ABC):
    """Turns one demo into one instruction per step."""

    #: stored in `instructions.attrs["labeler"]`; a demo labeled by the same id can be skipped.
    name: str
    #: whether re-runs skip demos this labeler already labeled (expensive labelers).
    resumable: bool = False

    @abstractmethod
    def label_demo(self, demo: DemoSteps) -> list[ParsedInstruction]:
        """One ParsedInstruction per step (parsed=False where no label could be made)."""


def label_counts(labels: list[ParsedInstruction]) -> Counter[str]:
    """Counts per phase verb; unparsed steps count as "unparsed", verb-less ones as "other"."""
    c: Counter[str] = Counter()
    for s in labels:
        c["unparsed" if not s.parsed else (action_verb(s.next_action) or "other")] += 1
    return c


class KinematicLabeler(Labeler):
    """Deterministic phase labels from δM^t, the gripper and the object-relative state.

    Args:
        window: look-ahead steps over which δM^t is averaged (the label says what comes next).
        move_eps: translation per step (m) below which the EEF counts as still.
        rot_eps: rotation per step (rad) above which a still EEF is "aligning" its orientation.
        grip_eps: finger-width change per step (m) that counts as closing/opening.
        near: EEF-object distance (m) within which the object is "at" the gripper.
        xy_aligned: horizontal distance (m) within which the gripper is "above" the object.
        directions: name the horizontal direction from the gripper to the object in the approach
            and align instructions ("..., moving forward and left."), robot-centred (world +x is
            forward, away from the base; +y is left). With a policy that does not observe the
            object's pose, this is what the instruction knows and the policy does not.
        direction_eps: per-axis offset (m) below which that axis is not named.
    """

    name = "kinematic-v1"

    def __init__(
        self,
        window: int = 5,
        move_eps: float = 0.0015,
        rot_eps: float = 0.01,
        grip_eps: float = 0.0006,
        near: float = 0.03,
        xy_aligned: float = 0.015,
        directions: bool = False,
        direction_eps: float = 0.01,
    ) -> None:
        self.directions = directions
        self.direction_eps = direction_eps
        if directions:
            self.name = f"{KinematicLabeler.name}-dir"
        self.window = window
        self.move_eps = move_eps
        self.rot_eps = rot_eps
        self.grip_eps = grip_eps
        self.near = near
        self.xy_aligned = xy_aligned

    def label_demo(self, demo: DemoSteps, attempt_start: int = 0) -> list[ParsedInstruction]:
        """One label per step. From step `attempt_start` on, the grasp history (grasped, released)
        and the object's start height (lifted) are those of a new attempt: the expert oracle's
        labels after a rollout dropped the object (`ExpertOracle(recover=True)`)."""
        spec = object_spec(demo.env_name)
        motion = demo.motion().smoothed(self.window)
        eef = demo.obs[schema.EEF_POS].astype(np.float64)
        n = len(eef)
        obj = demo.obs.get(schema.OBJECT)
        usable = obj is not None and obj.ndim == 2 and obj.shape[1] >= spec.pos_slice[1]
        obj_pos = obj[:, slice(*spec.pos_slice)].astype(np.float64) if usable else None
        anchor = obj[:, slice(*spec.anchor_slice)].astype(np.float64) if usable and spec.anchor_slice else None
        width = motion.gripper_width
        open_width = float(np.max(width)) if n else 0.0
        out: list[ParsedInstruction] = []
        grasped = released = False
        for t in range(n):
            if t == attempt_start:
                grasped = released = False
            phase, cond = self._step(t, spec, eef, obj_pos, anchor, motion, width, open_width, grasped, released,
                                     start=attempt_start if t >= attempt_start else 0)
            grasped |= phase in ("lift", "carry", "place", "pull", "push", "hold_object")
            released |= grasped and phase in ("release", "retreat")
            action = self._action_text(phase, spec)
            if self.directions and phase in ("approach", "align") and obj_pos is not None:
                action = self._with_direction(action, obj_pos[t] - eef[t])
            out.append(ParsedInstruction(cond, action, cond, True, format_answer(cond, action)))
        return out

    # --- one step -------------------------------------------------------------------------------
    def _step(self, t, spec, eef, obj_pos, anchor, motion, width, open_width, grasped, released, start=0):  # noqa: ANN001
        dp = motion.dpos[t]
        dxy, dz = float(np.linalg.norm(dp[:2])), float(dp[2])
        speed = float(np.linalg.norm(dp))
        dg = float(motion.dgripper[t])
        closing, opening = dg < -self.grip_eps, dg > self.grip_eps
        is_open = width[t] > 0.85 * open_width and open_width > 0.01
        name = spec.name
        if obj_pos is None:
            rel = None
            dist = horiz = height = float("inf")
        else:
            rel = obj_pos[t] - eef[t]
            dist = float(np.linalg.norm(rel))
            horiz = float(np.linalg.norm(rel[:2]))
            height = float(-rel[2])  # EEF height above the object
        at_object = dist < (self.near * (1.7 if spec.articulated else 1.0))
        holding = (not is_open) and at_object and not opening
        lifted = obj_pos is not None and obj_pos[t, 2] > obj_pos[start, 2] + 0.01
        grip_word = "open" if is_open else "closed"

        # Condition: gripper state + spatial relation to the object, in words.
        if holding:
            where = "in the air" if lifted else "at its start position"
            cond = f"The gripper is closed and holding the {name} {where}." if not spec.articulated else (
                f"The gripper is closed around the {name}.")
        elif rel is None:
            cond = f"The gripper is {grip_word}."
        elif at_object:
            cond = f"The gripper is {grip_word} around the {name}."
        elif horiz < self.xy_aligned and height > 0:
            cond = f"The gripper is {grip_word} and directly above the {name}."
        elif dist < 0.10:
            cond = f"The gripper is {grip_word} and near the {name}."
        else:
            cond = f"The gripper is {grip_word} and far from the {name}."
        if released and not holding and rel is not None:
            cond = cond[:-1] + ", which has been released."

        # Phase.
        if closing and (at_object or not grasped):
            return "grasp", cond
        if opening and (grasped or at_object):
            return "release", cond
        if holding or (grasped and not is_open and not released):
            if spec.articulated:
                if speed < self.move_eps:
                    return "hold_object", cond
                # Pulling moves the hand away from the door body, pushing towards it.
                ref = anchor[t] if anchor is not None else obj_pos[t]
                return ("pull" if float(np.dot(dp, eef[t] - ref)) >= 0 else "push"), cond
            if speed < self.move_eps:
                if not lifted:
                    return "grasp", cond
                # a slow, settling descent with the object in the air is still placing it
                return ("place" if -dz > 0.2 * self.move_eps and -dz > dxy else "hold_object"), cond
            if dz > 0.5 * dxy:
                return "lift", cond
            if -dz > 0.5 * dxy:
                return "place", cond
            return "carry", cond
        if released or (grasped and is_open):
            return ("retreat" if speed >= self.move_eps else "hold"), cond
        # Free gripper, object not yet grasped.
        if speed < self.move_eps:
            if float(np.linalg.norm(motion.drot[t])) > self.rot_eps:
                return "align", cond
            return ("align" if not at_object else "grasp"), cond
        if horiz < self.xy_aligned * 2 and -dz > dxy:
            return "descend", cond
        if horiz < self.xy_aligned * 2 and dxy >= -dz:
            return "align", cond
        return "approach", cond

    def _with_direction(self, action: str, rel: np.ndarray) -> str:
        """`action` plus the horizontal direction of `rel` (object − EEF, world frame, m)."""
        words = []
        if abs(rel[0]) > self.direction_eps:
            words.append("forward" if rel[0] > 0 else "back")
        if abs(rel[1]) > self.direction_eps:
            words.append("left" if rel[1] > 0 else "right")
        # the clause's every form is listed by `action_texts` (the tiny vocabulary's source)
        return f"{action[:-1]}, moving {' and '.join(words)}." if words else action

    @classmethod
    def action_texts(cls, spec: ObjectSpec) -> list[str]:
        """Every Next Action either kinematic labeler can write for `spec`'s task: each phase's
        text and, for approach/align, each direction clause `_with_direction` can append."""
        texts = [cls._action_text(phase, spec) for phase in (*ACTION_VERBS, "hold_object")]
        clauses = [[a, b] for a in ("forward", "back", None) for b in ("left", "right", None)]
        for phase in ("approach", "align"):
            base = cls._action_text(phase, spec)
            for words in clauses:
                words = [w for w in words if w]
                if words:
                    texts.append(f"{base[:-1]}, moving {' and '.join(words)}.")
        return texts

    @staticmethod
    def _action_text(phase: str, spec: ObjectSpec) -> str:
        name, target = spec.name, spec.target
        if phase == "approach":
            return f"Approach the {name} with the gripper open."
        if phase == "align":
            return f"Align the gripper directly above the {name}."
        if phase == "descend":
            return f"Descend vertically toward the {name}."
        if phase == "grasp":
            return f"Grasp the {name} by closing the gripper."
        if phase == "lift":
            return f"Lift the {name} vertically."
        if phase == "carry":
            return f"Carry the {name} toward {target}."
        if phase == "place":
            return f"Place the {name} down onto {target}."
        if phase == "release":
            return f"Release the {name} by opening the gripper."
        if phase == "pull":
            return f"Pull the {name} to open the door."
        if phase == "push":
            return f"Push the {name} to close the door."
        if phase == "retreat":
            return f"Retreat away from the {name}."
        if phase == "hold_object":
            return f"Hold the {name} steady."
        return "Hold the gripper still."


def kinematic_labeler_from_name(name: str, window: int = 5) -> KinematicLabeler:
    """The kinematic labeler whose `name` an HDF5's `instructions.attrs["labeler"]` records, so a
    later labeling (an expert oracle at rollout) says exactly what the training labels say."""
    if name == KinematicLabeler.name:
        return KinematicLabeler(window=window)
    if name == f"{KinematicLabeler.name}-dir":
        return KinematicLabeler(window=window, directions=True)
    raise ValueError(f"not a kinematic labeler: {name!r} (known: {KinematicLabeler.name!r}, "
                     f"{KinematicLabeler.name + '-dir'!r})")
