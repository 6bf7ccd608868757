"""Load base policies from checkpoints: ours (Lightning `.ckpt`) and robomimic's `model_epoch_*.pth`.

Files are read by :func:`guides_pl.policies.checkpoint_io.read_checkpoint` (`weights_only=True`,
URLs refused, `zoo:NAME` checksummed): no pickled code runs, whatever the file holds. Ours need
nothing beyond tensors and plain Python; robomimic's need nothing either (it stores configs as
JSON strings and statistics as lists). The architecture class is looked up in
:data:`ARCHITECTURES`, never imported from a path stored in the file.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from guides_pl.policies.checkpoint_io import (  # noqa: F401 - re-exported: the loader's errors and reader
    CheckpointError,
    epoch_from_filename,
    local_checkpoint,
    read_checkpoint,
)
from guides_pl.policies.module import KIND, METADATA_KEY, BasePolicyModule

# architecture name (checkpoint["guides_pl"]["architecture"]) -> "module:Class"
ARCHITECTURES: dict[str, str] = {
    "bc_transformer": "guides_pl.policies.modeling_bc_transformer:BCTransformerModule",
    "diffusion_policy": "guides_pl.policies.modeling_diffusion:DiffusionPolicyModule",
}


def module_class(architecture: str, path: str | Path = "<checkpoint>") -> type[BasePolicyModule]:
    """The `BasePolicyModule` subclass registered for `architecture`."""
    import importlib

    if architecture not in ARCHITECTURES:
        raise CheckpointError(
            path, f"unknown architecture {architecture!r} in field 'guides_pl.architecture'; known: {sorted(ARCHITECTURES)}"
        )
    mod_name, cls_name = ARCHITECTURES[architecture].split(":")
    return getattr(importlib.import_module(mod_name), cls_name)


def checkpoint_format(ckpt: Mapping[str, Any]) -> str:
    """"guides_pl", "robomimic" or "unknown"."""
    if METADATA_KEY in ckpt:
        return "guides_pl"
    from guides_pl.policies.robomimic_import import is_robomimic_checkpoint

    return "robomimic" if is_robomimic_checkpoint(ckpt) else "unknown"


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
    ckpt = read_checkpoint(path, map_location)
    fmt = checkpoint_format(ckpt)
    if fmt == "guides_pl":
        module = _module_from_ours(ckpt, path)
    elif fmt == "robomimic":
        from guides_pl.policies.robomimic_import import module_from_robomimic

        module = module_from_robomimic(ckpt, path)
    else:
        from guides_pl.policies.robomimic_import import ROBOMIMIC_KEYS

        present = [k for k in ROBOMIMIC_KEYS if k in ckpt]
        if present:
            missing = [k for k in ROBOMIMIC_KEYS if k not in ckpt]
            raise CheckpointError(
                path, f"is a robomimic checkpoint (has {present}) without field(s) {missing}; robomimic 0.3's "
                "TrainUtils.save_model writes all of them (shape_metadata gives the obs shapes and action dim)"
            )
        raise CheckpointError(
            path,
            "is neither a guides-pl checkpoint (no 'guides_pl' metadata) nor a robomimic one (no 'model'/'config'/"
            f"'algo_name'); top-level keys: {sorted(map(str, ckpt))[:10]}",
        )
    if architecture is not None and module.architecture != architecture:
        raise CheckpointError(path, f"is a {module.architecture!r} checkpoint, expected {architecture!r}")
    if obs_keys is not None:
        check_obs_keys(module, obs_keys, path)
    return module.eval()


def _module_from_ours(ckpt: dict[str, Any], path: Path) -> BasePolicyModule:
    meta = ckpt[METADATA_KEY]
    if not isinstance(meta, Mapping):
        raise CheckpointError(path, "field 'guides_pl' is not a dict")
    if meta.get("kind") != KIND:
        raise CheckpointError(
            path, f"field 'guides_pl.kind' is {meta.get('kind')!r}, not a base policy ({KIND!r}); load it with the "
            "loader of the layer that wrote it"
        )
    for field in ("architecture", "config", "shape_meta", "normalization"):
        if field not in meta:
            raise CheckpointError(path, f"field 'guides_pl.{field}' is missing")
    if "state_dict" not in ckpt:
        raise CheckpointError(path, "field 'state_dict' is missing")
    cls = module_class(meta["architecture"], path)
    try:
        return cls.from_checkpoint_dict(ckpt)
    except RuntimeError as err:  # load_state_dict mismatch
        raise CheckpointError(path, f"weights do not fit a {meta['architecture']!r} built from its config: {err}") from err


def check_obs_keys(module: BasePolicyModule, obs_keys: Iterable[str], path: str | Path = "<checkpoint>") -> None:
    """Raise if `obs_keys` differs from the keys `module` was trained on."""
    known = list((module.shape_meta or {}).get("obs", {}))
    given = list(obs_keys)
    unknown = [k for k in given if k not in known]
    missing = [k for k in known if k not in given]
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"obs keys {unknown} are unknown to this checkpoint")
        if missing:
            parts.append(f"it needs {missing}")
        raise CheckpointError(path, "; ".join(parts) + f" (trained on {known})")


def load_weights_into(module: BasePolicyModule, ref: str | Path) -> None:
    """`init_from`: copy a checkpoint's policy weights and normalization into `module.policy`.

    The source must be of the same architecture, with the same observation keys and shapes and
    action dimension as the module (built from the current data module)."""
    src = load_policy_module(ref)
    path = str(ref)
    if src.architecture != module.architecture:
        raise CheckpointError(path, f"init_from is a {src.architecture!r} checkpoint; this module is {module.architecture!r}")
    assert module.policy is not None and module.shape_meta is not None and src.shape_meta is not None
    check_obs_keys(src, module.shape_meta["obs"], path)
    for k, shape in module.shape_meta["obs"].items():
        if list(src.shape_meta["obs"][k]) != list(shape):
            raise CheckpointError(path, f"obs key {k!r} has shape {src.shape_meta['obs'][k]} there, {list(shape)} here")
    if int(src.shape_meta["action_dim"]) != int(module.shape_meta["action_dim"]):
        raise CheckpointError(
            path, f"action_dim is {src.shape_meta['action_dim']} there, {module.shape_meta['action_dim']} here"
        )
    # Rebuild with the checkpoint's key order (robomimic concatenates features in sorted key
    # order; ours in data-module order) and its normalization, which is part of what it learned.
    module.build(
        {**src.shape_meta, "obs": {k: src.shape_meta["obs"][k] for k in src.shape_meta["obs"]}},
        normalizer=copy.deepcopy(src.policy.normalizer) if hasattr(src.policy, "normalizer") else None,
        env_args=module.env_args or src.env_args,
        task_descriptions=module.task_descriptions or src.task_descriptions,
    )
    module.policy.train(module.training)
    try:
        module.policy.load_state_dict(src.policy.state_dict())
    except RuntimeError as err:
        diff = _config_diff(module, src)
        raise CheckpointError(path, f"weights do not fit this module's config (differs in {diff}): {err}") from err
    module.source = {"init_from": path, **(src.source or {})}


def _config_diff(a: BasePolicyModule, b: BasePolicyModule) -> list[str]:
    import dataclasses

    da, db = dataclasses.asdict(a.config), dataclasses.asdict(b.config)
    return [f"{k}: {db.get(k)!r} there vs {da.get(k)!r} here" for k in da if da.get(k) != db.get(k)]


def wandb_run_id(path: str | Path) -> str | None:
    """The wandb run id stored in our checkpoint (None for robomimic's or when absent).

    Lightning creates logger experiments before any checkpoint hook runs, so to keep logging
    into the same run on `--ckpt_path` resume, pass this as `WandbLogger(id=..., resume="allow")`
    when building the trainer (the CLI does it from `--ckpt_path`)."""
    ckpt = read_checkpoint(path)
    meta = ckpt.get(METADATA_KEY) or {}
    run_id = meta.get("wandb_run_id") if isinstance(meta, Mapping) else None
    return str(run_id) if run_id else None
