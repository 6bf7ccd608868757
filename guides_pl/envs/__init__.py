"""Environments layer: robosuite envs from robomimic `env_args`, task descriptions, scripted
experts and demo collection.

Imports are lazy (robosuite takes seconds to import); nothing here imports torch, so collection
workers stay light and never load triton after a MuJoCo EGL context exists.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from guides_pl.data.tasks import task_description
    from guides_pl.envs.collect import collect, iter_attempts
    from guides_pl.envs.collect_datamodule import CollectingDataModule
    from guides_pl.envs.factory import RobosuiteEnv, default_env_args, make_env

_LAZY = {
    "CollectingDataModule": "guides_pl.envs.collect_datamodule",
    "collect": "guides_pl.envs.collect",
    "iter_attempts": "guides_pl.envs.collect",
    "RobosuiteEnv": "guides_pl.envs.factory",
    "default_env_args": "guides_pl.envs.factory",
    "make_env": "guides_pl.envs.factory",
    "task_description": "guides_pl.data.tasks",
}

__all__ = ["CollectingDataModule", "RobosuiteEnv", "collect", "default_env_args", "iter_attempts", "make_env", "task_description"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'guides_pl.envs' has no attribute {name!r}")
