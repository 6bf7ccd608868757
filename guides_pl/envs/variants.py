"""Narrow-placement variants of robosuite tasks, for experiments with a *blind* policy.

A policy that sees proprioception only (no object pose) cannot find an object that may lie
anywhere on the table; with the object's start confined to a few centimetres (as robosuite's own
Lift does: ±3 cm) it can succeed part of the time from its training alone, and an instruction
that names the direction to the object carries what it lacks. These variants give Stack and
PickPlaceCan Lift's placement range:

| env | object start (x, y around the task's reference point) | robosuite default |
|---|---|---|
| `StackNarrow` | cubeA in ±3 cm around (0, -0.10), cubeB in ±2 cm around (0, +0.10) | both in ±8 cm around the table centre |
| `PickPlaceCanNarrow` | can in ±3 cm around the centre of bin 1 | anywhere in bin 1 |

Everything else (objects, goals, rewards, success, horizon) is the parent task's. The classes
register with robosuite when this module is imported (robosuite's `EnvMeta`), so
`robosuite.make("StackNarrow")` works afterwards; `RobosuiteEnv` imports this module for these
names, and an HDF5 file's `env_args` then replays like any robosuite task's.
"""

from __future__ import annotations

from robosuite.environments.manipulation.pick_place import PickPlaceCan
from robosuite.environments.manipulation.stack import Stack
from robosuite.utils.placement_samplers import SequentialCompositeSampler, UniformRandomSampler

from guides_pl.envs.tasks import VARIANT_PARENTS, parent_task

__all__ = ["VARIANT_PARENTS", "PickPlaceCanNarrow", "StackNarrow", "parent_task"]

LIFT_HALF_RANGE = 0.03  # robosuite Lift's cube range, the reference for "narrow"


class StackNarrow(Stack):
    """Stack with cubeA (picked) and cubeB (target) in two small squares 20 cm apart."""

    def _load_model(self) -> None:
        self.placement_initializer = None  # a hard reset rebuilds the cubes: rebuild the sampler too
        super()._load_model()
        h = LIFT_HALF_RANGE
        sampler = SequentialCompositeSampler(name="ObjectSampler")
        for cube, y, half in ((self.cubeA, -0.10, h), (self.cubeB, 0.10, 0.02)):
            sampler.append_sampler(
                UniformRandomSampler(
                    name=f"{cube.name}Sampler", mujoco_objects=cube, x_range=[-half, half],
                    y_range=[y - half, y + half], rotation=None, ensure_object_boundary_in_range=False,
                    ensure_valid_placement=True, reference_pos=self.table_offset, z_offset=0.01, rng=self.rng,
                )
            )
        self.placement_initializer = sampler


class PickPlaceCanNarrow(PickPlaceCan):
    """PickPlaceCan with the can's start within ±3 cm of bin 1's centre."""

    def _get_placement_initializer(self) -> None:
        super()._get_placement_initializer()
        old = self.placement_initializer
        can = self.objects[self.object_to_id["can"]]
        # the other objects are hidden in single-object mode, but are still placed in bin 1 first:
        # place the can first in its square, then the rest around it anywhere in the bin
        rest = old.samplers["CollisionObjectSampler"]
        rest.mujoco_objects = [o for o in rest.mujoco_objects if o is not can]
        h = LIFT_HALF_RANGE
        new = SequentialCompositeSampler(name="ObjectSampler")
        new.append_sampler(
            UniformRandomSampler(
                name="CanSampler", mujoco_objects=can, x_range=[-h, h], y_range=[-h, h], rotation=self.z_rotation,
                rotation_axis="z", ensure_object_boundary_in_range=False, ensure_valid_placement=True,
                reference_pos=self.bin1_pos, z_offset=self.z_offset, rng=self.rng,
            )
        )
        for name, sampler in old.samplers.items():
            new.append_sampler(sampler, old.sample_args[name])
        self.placement_initializer = new
