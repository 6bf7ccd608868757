"""Load base policies from checkpoints: ours (Lightning `.ckpt`) and robomimic's `model_epoch_*.pth`.

Files are read by :func:`guides_pl.policies.checkpoint_io.read_checkpoint` (`weights_only=True`,
URLs refused, `zoo:NAME` checksummed): no pickled code runs, whatever the file holds. Ours need
nothing beyond tensors and plain Python; robomimic's need nothing either (it stores configs as
JSON strings and statistics as lists). The architecture class is looked up in
:data:`ARCHITECTURES`, never imported from a path stored in the file.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from guides_pl.policies.checkpoint_build import (  # noqa: F401 - re-exported: init_from and the format check
    architecture_of,
    check_obs_keys,
    checkpoint_format,
    load_weights_into,
    module_from_checkpoint,
)
from guides_pl.policies.checkpoint_io import (  # noqa: F401 - re-exported: the loader's errors and reader
    METADATA_KEY,
    CheckpointError,
    epoch_from_filename,
    local_checkpoint,
    read_checkpoint,
)
from guides_pl.policies.module import BasePolicyModule

# architecture name (checkpoint["guides_pl"]["architecture"]) -> "module:Class"
ARCHITECTURES: dict[str, str] = {
    "bc_transformer": "guides_pl.policies.lightning_modules:BCTransformerModule",
    "diffusion_policy": "guides_pl.policies.lightning_modules:DiffusionPolicyModule",
}


def module_class(architecture: str, path: str | Path = "<checkpoint>") -> type[BasePolicyModule]:
    """The `BasePolicyModule` subclass registered for `architecture`."""
    if architecture not in ARCHITECTURES:
        raise CheckpointError(
            path, f"unknown architecture {architecture!r} in field 'guides_pl.architecture'; known: {sorted(ARCHITECTURES)}"
        )
    mod_name, cls_name = ARCHITECTURES[architecture].split(":")
    return getattr(importlib.import_module(mod_name), cls_name)


def load_policy_module(
    path: str | Path,
    map_location: Any = "cpu",
    obs_keys: Iterable[str] | None = None,
    architecture: str | None = None,
) -> BasePolicyModule:
    """A base policy module from our `.ckpt`, a robomimic `.pth`, or `zoo:NAME`, in eval mode.

    Args:
        path: checkpoint file (or `zoo:NAME`).
        map_location: as for `torch.load`.
        obs_keys: if given, every key must be one the checkpoint was trained on (clear error
            otherwise); keys the policy needs but that are not listed are reported too.
        architecture: if given, the checkpoint must be of this architecture.
    """
    path = local_checkpoint(path)
    return policy_module_from_dict(read_checkpoint(path, map_location), path, obs_keys, architecture)


def policy_module_from_dict(
    ckpt: Mapping[str, Any],
    path: str | Path,
    obs_keys: Iterable[str] | None = None,
    architecture: str | None = None,
) -> BasePolicyModule:
    """:func:`load_policy_module` of a checkpoint dict already read from `path` (read the file
    once when its metadata is needed too)."""
    path = Path(path)
    cls = module_class(architecture_of(ckpt, path), path)
    module = module_from_checkpoint(ckpt, path, cls)
    if architecture is not None and module.architecture != architecture:
        raise CheckpointError(path, f"is a {module.architecture!r} checkpoint, expected {architecture!r}")
    if obs_keys is not None:
        check_obs_keys(module, obs_keys, path)
    return module.eval()


def wandb_run_id(path: str | Path) -> str | None:
    """The wandb run id stored in our checkpoint (None for robomimic's or when absent).

    Lightning creates logger experiments before any checkpoint hook runs, so to keep logging
    into the same run on `--ckpt_path` resume, pass this as `WandbLogger(id=..., resume="allow")`
    when building the trainer (the CLI does it from `--ckpt_path`)."""
    ckpt = read_checkpoint(path)
    meta = ckpt.get(METADATA_KEY) or {}
    run_id = meta.get("wandb_run_id") if isinstance(meta, Mapping) else None
    return str(run_id) if run_id else None
