"""Scripted experts, one module per task family; `get_expert(env_name)` picks the right one."""

from __future__ import annotations

from guides_pl.envs.experts.base import ScriptedExpert, Style
from guides_pl.envs.experts.door import DoorExpert
from guides_pl.envs.experts.nut_assembly import NutAssemblySquareExpert
from guides_pl.envs.experts.pick_place import LiftExpert, PickPlaceCanExpert, StackExpert

EXPERTS: dict[str, type[ScriptedExpert]] = {
    name: cls
    for cls in (LiftExpert, StackExpert, PickPlaceCanExpert, DoorExpert, NutAssemblySquareExpert)
    for name in cls.env_names
}


def get_expert(env_name: str, variety: float = 1.0) -> ScriptedExpert:
    """A fresh expert for `env_name`; `variety` in [0, 1] scales per-episode style noise
    (0: the nominal expert, same motion style every episode)."""
    try:
        cls = EXPERTS[env_name]
    except KeyError:
        raise ValueError(f"no scripted expert for {env_name!r}; experts exist for {sorted(EXPERTS)}") from None
    return cls(variety=variety)


__all__ = ["EXPERTS", "ScriptedExpert", "Style", "get_expert"]
