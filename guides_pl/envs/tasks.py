"""Natural-language task descriptions T_str of robosuite tasks (the GUIDES prompt's "Task:")."""

from __future__ import annotations

import re
from typing import Any

TASK_DESCRIPTIONS: dict[str, str] = {
    "Lift": "pick up the cube and lift it",
    "Stack": "pick up the red cube and stack it on the green cube",
    "PickPlaceCan": "pick up the can and place it in its compartment of the other bin",
    "PickPlaceMilk": "pick up the milk carton and place it in its compartment of the other bin",
    "PickPlaceBread": "pick up the bread and place it in its compartment of the other bin",
    "PickPlaceCereal": "pick up the cereal box and place it in its compartment of the other bin",
    "PickPlace": "place each object in its compartment of the other bin",
    "Door": "turn the door handle and pull the door open",
    "NutAssemblySquare": "fit the square nut onto the square peg",
    "NutAssemblyRound": "fit the round nut onto the round peg",
    "NutAssembly": "fit the square nut onto the square peg and the round nut onto the round peg",
    "Wipe": "wipe the markings off the table",
    "ToolHang": "insert the hook into the stand and hang the tool on it",
    "TwoArmLift": "lift the pot by its handles with both arms",
    "TwoArmPegInHole": "insert the peg into the hole",
    "TwoArmHandover": "hand the hammer over from one arm to the other",
    "TwoArmTransport": "move the object from one bin to the other with both arms",
}


#: narrow-placement variants (guides_pl.envs.variants) -> the robosuite task they narrow; experts,
#: task text, labels and the oracle are the parent's.
VARIANT_PARENTS: dict[str, str] = {"StackNarrow": "Stack", "PickPlaceCanNarrow": "PickPlaceCan"}


def parent_task(env_name: str) -> str:
    """The robosuite task a variant narrows (`env_name` itself for every other env)."""
    return VARIANT_PARENTS.get(env_name, env_name)


def _split_camel(name: str) -> str:
    name = name.replace("PnP", "PickAndPlace")  # RoboCasa's abbreviation
    return " ".join(w.lower() for w in re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+", name))


def task_description(env_name: str, env: Any | None = None) -> str:
    """The instruction for `env_name`, e.g. Lift -> "pick up the cube and lift it".

    Unknown envs: the episode's own language goal when `env` (a RobosuiteEnv or robosuite env)
    provides one (RoboCasa's `get_ep_meta()["lang"]`), else the name split into words."""
    if parent_task(env_name) in TASK_DESCRIPTIONS:
        return TASK_DESCRIPTIONS[parent_task(env_name)]
    raw = getattr(env, "env", env)
    get_meta = getattr(raw, "get_ep_meta", None)
    if callable(get_meta):
        lang = get_meta().get("lang")
        if isinstance(lang, str) and lang.strip():
            return lang.strip()
    return _split_camel(env_name)
