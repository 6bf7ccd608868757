"""A policy module of a known class from a loaded checkpoint dict (ours or robomimic's), and
`init_from` warm starts.

This sits below the architecture registry (:mod:`guides_pl.policies.checkpoint`) and below the
modules it builds: the class is always passed in (`init_from` uses the warm-started module's own
class), so `module.py` can warm-start without importing the loader that imports it.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from guides_pl.policies.checkpoint_io import (
    BASE_POLICY_KIND,
    METADATA_KEY,
    CheckpointError,
    local_checkpoint,
    read_checkpoint,
)


def checkpoint_format(ckpt: Mapping[str, Any]) -> str:
    """"guides_pl", "robomimic" or "unknown"."""
    if METADATA_KEY in ckpt:
        return "guides_pl"
    from guides_pl.policies.robomimic_import import is_robomimic_checkpoint

    return "robomimic" if is_robomimic_checkpoint(ckpt) else "unknown"


def architecture_of(ckpt: Mapping[str, Any], path: str | Path) -> str:
    """The architecture a base-policy checkpoint holds; raises `CheckpointError` naming the file
    and field for anything that is not one (a guidance checkpoint, a foreign dict, missing fields)."""
    fmt = checkpoint_format(ckpt)
    if fmt == "robomimic":
        return "bc_transformer"
    if fmt == "unknown":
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
    meta = ckpt[METADATA_KEY]
    if not isinstance(meta, Mapping):
        raise CheckpointError(path, "field 'guides_pl' is not a dict")
    if meta.get("kind") != BASE_POLICY_KIND:
        raise CheckpointError(
            path, f"field 'guides_pl.kind' is {meta.get('kind')!r}, not a base policy ({BASE_POLICY_KIND!r}); load it "
            "with the loader of the layer that wrote it"
        )
    for name in ("architecture", "config", "shape_meta", "normalization"):
        if name not in meta:
            raise CheckpointError(path, f"field 'guides_pl.{name}' is missing")
    if "state_dict" not in ckpt:
        raise CheckpointError(path, "field 'state_dict' is missing")
    return str(meta["architecture"])


def module_from_checkpoint(ckpt: Mapping[str, Any], path: str | Path, cls: type) -> Any:
    """A `cls` (a `BasePolicyModule` subclass of the checkpoint's architecture, see
    :func:`architecture_of`) carrying the checkpoint's weights, config and normalization."""
    path = Path(path)
    if checkpoint_format(ckpt) == "robomimic":
        from guides_pl.policies.robomimic_import import module_from_robomimic

        return module_from_robomimic(ckpt, path, cls)
    try:
        return cls.from_checkpoint_dict(ckpt)
    except RuntimeError as err:  # load_state_dict mismatch
        arch = ckpt[METADATA_KEY]["architecture"]
        raise CheckpointError(path, f"weights do not fit a {arch!r} built from its config: {err}") from err


def check_obs_keys(module: Any, obs_keys: Iterable[str], path: str | Path = "<checkpoint>") -> None:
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


def load_weights_into(module: Any, ref: str | Path) -> None:
    """`init_from`: copy a checkpoint's policy weights and normalization into `module.policy`.

    The source must be of the same architecture, with the same observation keys and shapes and
    action dimension as the module (built from the current data module). It is rebuilt as
    `type(module)`, so this needs no architecture registry."""
    path = str(ref)
    local = local_checkpoint(ref)  # `zoo:NAME` fetched and verified; errors below name the local file
    ckpt = read_checkpoint(local)
    arch = architecture_of(ckpt, local)
    if arch != module.architecture:
        raise CheckpointError(path, f"init_from is a {arch!r} checkpoint; this module is {module.architecture!r}")
    src = module_from_checkpoint(ckpt, local, type(module)).eval()
    del ckpt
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


def _config_diff(a: Any, b: Any) -> list[str]:
    da, db = dataclasses.asdict(a.config), dataclasses.asdict(b.config)
    return [f"{k}: {db.get(k)!r} there vs {da.get(k)!r} here" for k in da if da.get(k) != db.get(k)]
