"""Build a `GuidablePolicy` for inference from a checkpoint: torch and the policy modules only.

A rollout worker needs the policy, not its LightningModule: importing Lightning costs seconds per
worker start. This loader reads the file through the one checkpoint reader
(:func:`guides_pl.policies.checkpoint_io.read_checkpoint`: weights only, URLs refused, `zoo:`
checksummed) and rebuilds the policy from the checkpoint's metadata exactly as
`BasePolicyModule.from_checkpoint_dict` does (config → policy class, normalization statistics,
`state_dict["policy.*"]`), without building the module. robomimic `model_epoch_*.pth` files are
read through `guides_pl.policies.robomimic_import`'s translation. Nothing here imports Lightning
(tests/test_inference_loader.py checks it in a fresh interpreter).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from guides_pl.policies.checkpoint_io import (
    METADATA_KEY,
    CheckpointError,
    epoch_from_filename,
    local_checkpoint,
    read_checkpoint,
)
from guides_pl.policies.config_fields import config_from_dict
from guides_pl.policies.guidable import GuidablePolicy
from guides_pl.policies.normalizer import Normalizer

KIND = "base-policy"
_POLICY_PREFIX = "policy."

# architecture (checkpoint["guides_pl"]["architecture"]) -> ("module:Policy", "module:Config")
POLICY_CLASSES: dict[str, tuple[str, str]] = {
    "bc_transformer": ("guides_pl.policies.modeling_bc_transformer:BCTransformerPolicy",
                       "guides_pl.policies.configuration_bc_transformer:BCTransformerConfig"),
    "diffusion_policy": ("guides_pl.policies.modeling_diffusion:DiffusionPolicy",
                         "guides_pl.policies.configuration_diffusion:DiffusionConfig"),
}


@dataclass
class InferencePolicy:
    """A policy loaded for rollouts, with what its checkpoint says about it.

    Attributes:
        policy: the `GuidablePolicy`, in eval mode.
        metadata: `checkpoint["guides_pl"]` (for robomimic files: the same fields, translated).
        path: the local file it came from.
    """

    policy: GuidablePolicy
    metadata: dict[str, Any] = field(default_factory=dict)
    path: str = ""

    @property
    def shape_meta(self) -> dict[str, Any]:
        return dict(self.metadata.get("shape_meta") or {})


def _load(target: str) -> Any:
    mod, name = target.split(":")
    return getattr(importlib.import_module(mod), name)


def _config(config_class: type, config: Any, path: str | Path) -> Any:
    """As `BasePolicyModule.coerce_config`: the dataclass from a dict, unknown fields refused."""
    if isinstance(config, config_class):
        return config
    if not isinstance(config, Mapping):
        raise CheckpointError(path, f"field 'guides_pl.config' is a {type(config).__name__}, not a dict")
    try:
        return config_from_dict(config_class, config)  # the one unknown-field check (policies/config_fields.py)
    except ValueError as err:
        raise CheckpointError(path, f"field 'guides_pl.config': {err}") from None


def _shape_meta(shape_meta: Mapping[str, Any]) -> dict[str, Any]:
    """As `BasePolicyModule.build`: plain ints and lists, `obs_modalities` kept when present."""
    meta: dict[str, Any] = {
        "obs": {k: [int(x) for x in v] for k, v in shape_meta["obs"].items()},
        "action_dim": int(shape_meta["action_dim"]),
    }
    if shape_meta.get("obs_modalities"):
        meta["obs_modalities"] = {m: list(ks) for m, ks in shape_meta["obs_modalities"].items()}
    return meta


def build_policy(meta: Mapping[str, Any], path: str | Path = "<checkpoint>") -> GuidablePolicy:
    """An untrained policy from a `checkpoint["guides_pl"]`-shaped block (architecture, config,
    shape_meta, normalization); its weights are the caller's to load."""
    for name in ("architecture", "config", "shape_meta", "normalization"):
        if name not in meta:
            raise CheckpointError(path, f"field 'guides_pl.{name}' is missing")
    arch = str(meta["architecture"])
    if arch not in POLICY_CLASSES:
        raise CheckpointError(
            path, f"unknown architecture {arch!r} in field 'guides_pl.architecture'; known: {sorted(POLICY_CLASSES)}"
        )
    policy_path, config_path = POLICY_CLASSES[arch]
    config = _config(_load(config_path), meta["config"], path)
    return _load(policy_path)(config, _shape_meta(meta["shape_meta"]), Normalizer.from_dict(meta["normalization"]))


def policy_state(state_dict: Mapping[str, Any]) -> dict[str, Any]:
    """The policy's own entries of a module `state_dict` (`policy.*`, prefix removed)."""
    return {k[len(_POLICY_PREFIX):]: v for k, v in state_dict.items() if k.startswith(_POLICY_PREFIX)}


def load_state(policy: GuidablePolicy, state_dict: Mapping[str, Any], path: str | Path, strict: bool = True) -> None:
    """Load `policy.*` entries of a module state dict into `policy` (naming the file on a mismatch)."""
    try:
        policy.load_state_dict(policy_state(state_dict), strict=strict)
    except RuntimeError as err:
        raise CheckpointError(path, f"weights do not fit the policy its config describes: {err}") from err


def _from_ours(ckpt: Mapping[str, Any], path: Path) -> InferencePolicy:
    meta = ckpt[METADATA_KEY]
    if not isinstance(meta, Mapping):
        raise CheckpointError(path, "field 'guides_pl' is not a dict")
    if meta.get("kind") != KIND:
        raise CheckpointError(
            path, f"field 'guides_pl.kind' is {meta.get('kind')!r}, not a base policy ({KIND!r}); load it with the "
            "loader of the layer that wrote it"
        )
    if "state_dict" not in ckpt:
        raise CheckpointError(path, "field 'state_dict' is missing")
    policy = build_policy(meta, path)
    load_state(policy, ckpt["state_dict"], path)
    return InferencePolicy(policy=policy.eval(), metadata=dict(meta), path=str(path))


def _from_robomimic(ckpt: Mapping[str, Any], path: Path) -> InferencePolicy:
    # The translation is robomimic_import's (lightning-free); only the module around it is skipped.
    from guides_pl.policies import robomimic_import as rm

    cfg = rm._robomimic_config(ckpt, path)
    config = rm.config_from_robomimic(cfg, path)
    shape_meta = _shape_meta(rm.shape_meta_from_robomimic(ckpt, cfg, path))
    normalizer = rm.normalizer_from_robomimic(ckpt, shape_meta, path)
    policy = _load(POLICY_CLASSES["bc_transformer"][0])(config, shape_meta, normalizer)
    weights = ckpt["model"]
    if not isinstance(weights, Mapping) or not all(str(k).startswith(_POLICY_PREFIX) for k in weights):
        raise CheckpointError(path, "field 'model' is not a robomimic nets state_dict with 'policy.*' entries")
    try:
        policy.net.load_state_dict(policy_state(weights), strict=True)
    except RuntimeError as err:
        raise CheckpointError(path, f"weights do not match the architecture its config describes: {err}") from err
    env_meta = ckpt.get("env_metadata") or None
    meta = {"kind": "robomimic", "architecture": "bc_transformer", "shape_meta": shape_meta,
            "env_args": dict(env_meta) if env_meta else None, "task_descriptions": rm._task_descriptions(env_meta),
            "source": {"format": "robomimic", "path": str(path), "epoch": epoch_from_filename(path)}}
    return InferencePolicy(policy=policy.eval(), metadata=meta, path=str(path))


def load_inference_policy(ref: str | Path, map_location: Any = "cpu") -> InferencePolicy:
    """The base policy of our `.ckpt`, a robomimic `.pth` or `zoo:NAME`, for inference (eval mode).

    Same weights and normalization as `guides_pl.policies.checkpoint.load_policy_module(ref).policy`,
    without Lightning.
    """
    path = local_checkpoint(ref)
    ckpt = read_checkpoint(path, map_location)
    if METADATA_KEY in ckpt:
        return _from_ours(ckpt, path)
    from guides_pl.policies.robomimic_import import ROBOMIMIC_KEYS, is_robomimic_checkpoint

    if is_robomimic_checkpoint(ckpt):
        return _from_robomimic(ckpt, path)
    present = [k for k in ROBOMIMIC_KEYS if k in ckpt]
    raise CheckpointError(
        path, f"is neither a guides-pl checkpoint (no 'guides_pl' metadata) nor a robomimic one (has {present} of "
        f"{list(ROBOMIMIC_KEYS)}); top-level keys: {sorted(map(str, ckpt))[:10]}"
    )
