"""Picklable recipes for rollout policies, and the env metadata a checkpoint carries.

Rollout workers are spawned processes: they rebuild their policy from a `PolicySpec` (a
checkpoint path plus options), never from a pickled module, so a worker's policy is exactly what
a user would get by loading the checkpoint. `PolicySpec.entry` names the builder as
"module:function" (or one of the aliases in `POLICY_ENTRIES`); it is imported inside the worker,
which lets upper layers (the guided policy of `guides_pl.guidance`) plug in without this module
importing them.

A builder is `builder(checkpoint: str | None, **options) -> RolloutPolicy`.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

# Built-in builder aliases. Modules are imported lazily, in the process that builds the policy.
POLICY_ENTRIES: dict[str, str] = {
    "checkpoint": "guides_pl.evaluation.rollout_policy:from_checkpoint",
    "replay": "guides_pl.evaluation.rollout_policy:from_demos",
    "guided": "guides_pl.guidance.rollout_policy:from_spec",
    "reflective": "guides_pl.reflector.rollout:from_spec",
}


@dataclass(frozen=True)
class PolicySpec:
    """What a worker needs to rebuild a rollout policy.

    Attributes:
        entry: an alias from `POLICY_ENTRIES` or "package.module:function".
        checkpoint: local path of the checkpoint (resolve `zoo:NAME` before building a spec).
        options: keyword arguments of the builder; must be picklable (JSON-able is best, it
            lands in the result JSON).
    """

    entry: str = "checkpoint"
    checkpoint: str | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def resolve_entry(entry: str) -> Callable[..., Any]:
    """The builder function named by `entry` (alias or "module:function")."""
    target = POLICY_ENTRIES.get(entry, entry)
    if ":" not in target:
        raise ValueError(
            f"policy entry {entry!r} is neither a known alias ({', '.join(POLICY_ENTRIES)}) "
            "nor of the form 'package.module:function'"
        )
    module_name, func_name = target.split(":", 1)
    module = importlib.import_module(module_name)
    try:
        return getattr(module, func_name)
    except AttributeError as err:
        raise ValueError(f"policy entry {entry!r}: module {module_name!r} has no {func_name!r}") from err


def build_policy(spec: PolicySpec) -> Any:
    """Build the rollout policy a spec describes (call this inside the worker process)."""
    return resolve_entry(spec.entry)(spec.checkpoint, **spec.options)


class MissingEnvMetadata(ValueError):
    """A checkpoint or dataset has no `env_args` to rebuild its environment from."""


def read_checkpoint_metadata(path: str | Path) -> dict[str, Any]:
    """The `checkpoint["guides_pl"]` block of one of our checkpoints, or a robomimic
    `model_epoch_*.pth`'s `env_metadata` mapped onto `{"env_args": ...}`
    (:func:`guides_pl.policies.checkpoint_io.read_checkpoint_metadata`, imported here on first
    use: torch stays out of processes that only build specs)."""
    from guides_pl.policies.checkpoint_io import read_checkpoint_metadata as read

    return read(path)


def env_args_from_checkpoint(path: str | Path) -> dict[str, Any]:
    """`env_args` stored in a checkpoint; raises `MissingEnvMetadata` naming file and field."""
    meta = read_checkpoint_metadata(path)
    env_args = meta.get("env_args")
    if isinstance(env_args, str):
        env_args = json.loads(env_args)
    if not isinstance(env_args, dict) or "env_name" not in env_args:
        field_name = ("env_metadata (a robomimic checkpoint's)" if meta.get("kind") == "robomimic" or not meta
                      else "checkpoint['guides_pl']['env_args']")
        raise MissingEnvMetadata(
            f"{path}: checkpoint has no environment metadata (field {field_name} with an 'env_name'); "
            "pass the dataset it was trained on (--dataset) or --env-args"
        )
    return env_args


def env_args_from_dataset(path: str | Path) -> dict[str, Any]:
    """`env_args` of a robomimic HDF5 (attribute `data.env_args`, JSON)."""
    import h5py

    from guides_pl.data import schema

    with h5py.File(path, "r") as f:
        if schema.DATA_GROUP not in f or schema.ATTR_ENV_ARGS not in f[schema.DATA_GROUP].attrs:
            raise MissingEnvMetadata(f"{path}: no attribute '{schema.DATA_GROUP}/{schema.ATTR_ENV_ARGS}'")
        raw = f[schema.DATA_GROUP].attrs[schema.ATTR_ENV_ARGS]
    env_args = json.loads(raw if isinstance(raw, str) else bytes(raw).decode())
    if not isinstance(env_args, dict) or "env_name" not in env_args:
        raise MissingEnvMetadata(f"{path}: '{schema.DATA_GROUP}/{schema.ATTR_ENV_ARGS}' has no 'env_name'")
    return env_args
