"""The one policy registry: architecture name → policy class, config class, Lightning module.

A checkpoint names its architecture (``checkpoint["guides_pl"]["architecture"]``); every loader
looks the classes up here, never imports a path stored in the file. Adding a policy is one
:func:`register_policy` call (docs/architecture.md, "a new policy"). Classes may be given as
``"module:Class"`` strings, resolved on first use, so that reading the registry imports neither
Lightning nor a policy's heavy dependencies (a rollout worker needs only the policy class).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from guides_pl.policies.checkpoint_io import CheckpointError


def _resolve(target: type | str) -> type:
    if isinstance(target, type):
        return target
    mod, name = target.split(":")
    return getattr(importlib.import_module(mod), name)


def _dotted(target: type | str) -> str:
    if isinstance(target, type):
        return f"{target.__module__}.{target.__qualname__}"
    return target.replace(":", ".")


@dataclass(frozen=True)
class PolicyEntry:
    """One registered architecture.

    Attributes:
        name: the checkpoints' `architecture` field.
        policy: the `GuidablePolicy` subclass, built as `policy(config, shape_meta, normalizer)`.
        config: its hyper-parameter dataclass.
        module: the `BasePolicyModule` subclass that trains it (wraps a built policy).
        legacy_paths: dotted class paths the module had in older checkpoints' hyper-parameters
            (`_class_path`, `guides_pl.class_path`); they read as `module_path`.
    """

    name: str
    policy: type | str
    config: type | str
    module: type | str
    legacy_paths: tuple[str, ...] = field(default=())

    def policy_class(self) -> type:
        return _resolve(self.policy)

    def config_class(self) -> type:
        return _resolve(self.config)

    def module_class(self) -> type:
        return _resolve(self.module)

    @property
    def module_path(self) -> str:
        """The module's dotted class path, as LightningCLI's `class_path` spells it."""
        return _dotted(self.module)


POLICIES: dict[str, PolicyEntry] = {}


def register_policy(name: str, *, policy: type | str, config: type | str, module: type | str,
                    legacy_paths: tuple[str, ...] = ()) -> PolicyEntry:
    """Register an architecture under `name` (the checkpoints' `architecture` field).

    Raises:
        ValueError: `name` is registered already with other classes.
    """
    entry = PolicyEntry(name, policy, config, module, tuple(legacy_paths))
    if name in POLICIES and POLICIES[name] != entry:
        raise ValueError(f"policy architecture {name!r} is registered already ({POLICIES[name]})")
    POLICIES[name] = entry
    return entry


def policy_entry(name: str, path: str | Path = "<checkpoint>") -> PolicyEntry:
    """The entry of architecture `name`; a `CheckpointError` naming `path` and the field otherwise."""
    if name not in POLICIES:
        raise CheckpointError(
            path, f"unknown architecture {name!r} in field 'guides_pl.architecture'; known: {sorted(POLICIES)}"
        )
    return POLICIES[name]


def entry_of_module(module_class: type) -> PolicyEntry | None:
    """The entry whose Lightning module is `module_class` or one of its bases (None: unregistered)."""
    paths = {_dotted(k) for k in module_class.__mro__}
    return next((e for e in POLICIES.values() if e.module_path in paths), None)


def current_class_path(class_path: str) -> str:
    """`class_path` as it reads today: a registered module's old path becomes its current one."""
    for entry in POLICIES.values():
        if class_path in entry.legacy_paths:
            return entry.module_path
    return class_path


def current_hparams(hparams: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's `hyper_parameters` with an old `_class_path` mapped to the current one."""
    out = dict(hparams)
    if isinstance(out.get("_class_path"), str):
        out["_class_path"] = current_class_path(out["_class_path"])
    return out


register_policy(
    "bc_transformer",
    policy="guides_pl.policies.modeling_bc_transformer:BCTransformerPolicy",
    config="guides_pl.policies.configuration_bc_transformer:BCTransformerConfig",
    module="guides_pl.policies.lightning_modules:BCTransformerModule",
    legacy_paths=("guides_pl.policies.modeling_bc_transformer.BCTransformerModule",),
)
register_policy(
    "diffusion_policy",
    policy="guides_pl.policies.modeling_diffusion:DiffusionPolicy",
    config="guides_pl.policies.configuration_diffusion:DiffusionConfig",
    module="guides_pl.policies.lightning_modules:DiffusionPolicyModule",
    legacy_paths=("guides_pl.policies.modeling_diffusion.DiffusionPolicyModule",),
)
