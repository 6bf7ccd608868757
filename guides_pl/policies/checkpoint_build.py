"""What a base-policy checkpoint holds, in one shape whoever wrote it, and `init_from` warm starts.

:func:`checkpoint_contents` turns a checkpoint dict (ours, or robomimic's translated by
:mod:`guides_pl.policies.robomimic_import`) into :class:`CheckpointContents`: our metadata block,
the training module's hyper-parameters and the policy's weights. :func:`build_policy` builds the
plain policy from it with classes it is given. This sits below the registry and the modules it
builds (the loader, :mod:`guides_pl.policies.checkpoint`, passes the registry's classes;
`init_from` builds into the warm-started module itself), so `module.py` can warm-start without
importing what imports it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from guides_pl.policies.checkpoint_io import (
    BASE_POLICY_KIND,
    GUIDANCE_KIND,
    METADATA_KEY,
    CheckpointError,
    local_checkpoint,
    read_checkpoint,
)
from guides_pl.policies.config_fields import config_from_dict
from guides_pl.policies.normalizer import Normalizer

_POLICY_PREFIX = "policy."
# Hyper-parameters Lightning / LightningCLI add, and those a rebuilt module must not act on again.
_NOT_INIT_ARGS = ("config", "_class_path", "_instantiator", "init_from")


@dataclass
class CheckpointContents:
    """A base-policy checkpoint in our terms.

    Attributes:
        metadata: the ``checkpoint["guides_pl"]`` block (docs/architecture.md, "Policies"); for a
            robomimic file the same fields, translated (its epochs, epoch definition and step).
        hparams: the training module's init arguments (optimizer, LR schedule, epoch definition).
        weights: the policy's state dict entries (no ``policy.`` prefix).
        weights_of: the policy's submodule they belong to ("net" for robomimic's nets, "" = all).
        format: "guides_pl" or "robomimic".
    """

    metadata: dict[str, Any]
    hparams: dict[str, Any] = field(default_factory=dict)
    weights: Mapping[str, Any] = field(default_factory=dict)
    weights_of: str = ""
    format: str = "guides_pl"

    @property
    def architecture(self) -> str:
        return str(self.metadata["architecture"])


def checkpoint_format(ckpt: Mapping[str, Any]) -> str:
    """"guides_pl", "robomimic" or "unknown"."""
    if METADATA_KEY in ckpt:
        return "guides_pl"
    from guides_pl.policies.robomimic_import import is_robomimic_checkpoint

    return "robomimic" if is_robomimic_checkpoint(ckpt) else "unknown"


def checkpoint_contents(ckpt: Mapping[str, Any], path: str | Path) -> CheckpointContents:
    """The contents of a base-policy checkpoint dict read from `path`; a `CheckpointError` naming
    the file and field for anything that is not one (a guidance checkpoint, a foreign dict,
    missing fields)."""
    fmt = checkpoint_format(ckpt)
    if fmt == "robomimic":
        from guides_pl.policies.robomimic_import import contents_from_robomimic

        meta, hparams, weights = contents_from_robomimic(ckpt, Path(path))
        return CheckpointContents(meta, hparams, weights, weights_of="net", format="robomimic")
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
        hint = (f"; pass its base checkpoint {meta.get('base_ckpt')!r} instead, or resume it with --ckpt_path"
                if meta.get("kind") == GUIDANCE_KIND else "; load it with the loader of the layer that wrote it")
        raise CheckpointError(
            path, f"field 'guides_pl.kind' is {meta.get('kind')!r}, not a base policy ({BASE_POLICY_KIND!r}){hint}"
        )
    for name in ("architecture", "config", "shape_meta", "normalization"):
        if name not in meta:
            raise CheckpointError(path, f"field 'guides_pl.{name}' is missing")
    if not isinstance(ckpt.get("state_dict"), Mapping):
        raise CheckpointError(path, "field 'state_dict' is missing")
    hparams = {k: v for k, v in dict(ckpt.get("hyper_parameters") or {}).items() if k not in _NOT_INIT_ARGS}
    return CheckpointContents(dict(meta), hparams, policy_state(ckpt["state_dict"]))


def policy_state(state_dict: Mapping[str, Any]) -> dict[str, Any]:
    """The policy's own entries of a module `state_dict` (`policy.*`, prefix removed)."""
    return {k[len(_POLICY_PREFIX):]: v for k, v in state_dict.items() if k.startswith(_POLICY_PREFIX)}


def plain_shape_meta(shape_meta: Mapping[str, Any]) -> dict[str, Any]:
    """`shape_meta` as plain ints and lists (`obs_modalities` kept when present)."""
    meta: dict[str, Any] = {
        "obs": {k: [int(x) for x in v] for k, v in shape_meta["obs"].items()},
        "action_dim": int(shape_meta["action_dim"]),
    }
    if shape_meta.get("obs_modalities"):
        meta["obs_modalities"] = {m: list(ks) for m, ks in shape_meta["obs_modalities"].items()}
    return meta


def policy_config(config_class: type, config: Any, path: str | Path = "<checkpoint>") -> Any:
    """The config dataclass from a checkpoint's dict (unknown fields refused, naming the field)."""
    if isinstance(config, config_class):
        return config
    if not isinstance(config, Mapping):
        raise CheckpointError(path, f"field 'guides_pl.config' is a {type(config).__name__}, not a dict")
    try:
        return config_from_dict(config_class, config)  # the one unknown-field check (policies/config_fields.py)
    except ValueError as err:
        raise CheckpointError(path, f"field 'guides_pl.config': {err}") from None


def build_policy(meta: Mapping[str, Any], policy_class: type, config_class: type,
                 path: str | Path = "<checkpoint>") -> Any:
    """An untrained `policy_class(config, shape_meta, normalizer)` from a `checkpoint["guides_pl"]`-
    shaped block (config, shape_meta, normalization); its weights are the caller's to load."""
    for name in ("config", "shape_meta", "normalization"):
        if name not in meta:
            raise CheckpointError(path, f"field 'guides_pl.{name}' is missing")
    config = policy_config(config_class, meta["config"], path)
    normalizer = Normalizer.from_dict(meta["normalization"])
    return policy_class(config, plain_shape_meta(meta["shape_meta"]), normalizer)


def load_weights(policy: Any, contents: CheckpointContents, path: str | Path, strict: bool = True) -> None:
    """Load the checkpoint's weights into `policy` (naming the file on a mismatch)."""
    target = getattr(policy, contents.weights_of) if contents.weights_of else policy
    try:
        target.load_state_dict(contents.weights, strict=strict)
    except RuntimeError as err:
        raise CheckpointError(path, f"weights do not fit a {contents.architecture!r} built from its config: {err}") from err


def check_obs_keys(known: Iterable[str], obs_keys: Iterable[str], path: str | Path = "<checkpoint>") -> None:
    """Raise if `obs_keys` differs from the keys a checkpoint was trained on (`known`)."""
    known, given = list(known), list(obs_keys)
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
    action dimension as the module (built from the current data module). The policy is rebuilt by
    the module itself (its own class and config), so this needs no registry."""
    path = str(ref)
    local = local_checkpoint(ref)  # `zoo:NAME` fetched and verified; errors below name the local file
    contents = checkpoint_contents(read_checkpoint(local), local)
    if contents.architecture != module.architecture:
        raise CheckpointError(path, f"init_from is a {contents.architecture!r} checkpoint; this module is "
                              f"{module.architecture!r}")
    src = plain_shape_meta(contents.metadata["shape_meta"])
    assert module.policy is not None and module.shape_meta is not None
    check_obs_keys(src["obs"], module.shape_meta["obs"], path)
    for k, shape in module.shape_meta["obs"].items():
        if list(src["obs"][k]) != list(shape):
            raise CheckpointError(path, f"obs key {k!r} has shape {src['obs'][k]} there, {list(shape)} here")
    if src["action_dim"] != int(module.shape_meta["action_dim"]):
        raise CheckpointError(path, f"action_dim is {src['action_dim']} there, {module.shape_meta['action_dim']} here")
    # Rebuild with the checkpoint's key order (robomimic concatenates features in sorted key
    # order; ours in data-module order) and its normalization, which is part of what it learned.
    meta = contents.metadata
    module.build(src, normalizer=Normalizer.from_dict(meta["normalization"]),
                 env_args=module.env_args or meta.get("env_args"),
                 task_descriptions=module.task_descriptions or meta.get("task_descriptions"))
    module.policy.train(module.training)
    try:
        load_weights(module.policy, contents, local)
    except CheckpointError as err:
        diff = _config_diff(module.config, policy_config(type(module.config), meta["config"], local))
        raise CheckpointError(path, f"weights do not fit this module's config (differs in {diff}): {err}") from err
    module.source = {"init_from": path, **(meta.get("source") or {})}


def _config_diff(here: Any, there: Any) -> list[str]:
    da, db = dataclasses.asdict(here), dataclasses.asdict(there)
    return [f"{k}: {db.get(k)!r} there vs {da.get(k)!r} here" for k in da if da.get(k) != db.get(k)]
