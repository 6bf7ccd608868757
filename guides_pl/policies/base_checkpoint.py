"""Base policy checkpoints loaded for building on them (the guidance fine-tune, its arms).

:func:`read_base_checkpoint` loads our `.ckpt`, robomimic's `model_epoch_*.pth` or `zoo:NAME`
with what a fine-tune needs to know about its base (metadata, hyper-parameters, E = the epochs
it trained, in its own epoch unit: a robomimic run's `epoch_every_n_steps`); :func:`base_from_metadata`
rebuilds the base stored inside a guidance checkpoint, so that file alone suffices.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from guides_pl.policies.checkpoint import LoadedPolicy, load_policy, policy_module
from guides_pl.policies.checkpoint_build import (
    CheckpointContents,
    build_policy,
    load_weights,
    policy_state,
)
from guides_pl.policies.guidable import GuidablePolicy
from guides_pl.policies.registry import current_class_path, policy_entry


@dataclass
class BaseCheckpoint:
    """A loaded base policy and what the guidance layer needs to know about it.

    Attributes:
        module: the `BasePolicyModule` (`.policy` is the `GuidablePolicy`).
        metadata: its ``checkpoint["guides_pl"]`` block (JSON-able).
        hparams: the module's hyper-parameters.
        epochs_trained: E, the base schedule (None when the checkpoint does not say).
        path: where it was loaded from (informational).
    """

    module: Any
    metadata: dict[str, Any]
    hparams: dict[str, Any] = field(default_factory=dict)
    epochs_trained: int | None = None
    path: str | None = None

    @property
    def epoch_definition(self) -> dict[str, Any]:
        return dict(self.metadata.get("epoch_definition") or {"kind": "dataset_pass"})


def read_base_checkpoint(ref: str) -> BaseCheckpoint:
    """Load a base policy checkpoint: our `.ckpt`, robomimic `model_epoch_*.pth`, or `zoo:NAME`
    (through the one loader, :func:`guides_pl.policies.checkpoint.load_policy`; the file is read once).

    Raises:
        FileNotFoundError: the file does not exist.
        CheckpointError: not a base policy (a guidance checkpoint: fine-tune from its base instead).
    """
    loaded = load_policy(ref)
    module = policy_module(loaded)
    return BaseCheckpoint(module=module, metadata=dict(loaded.metadata), hparams=_jsonable(module.hparams),
                          epochs_trained=loaded.epochs_trained, path=loaded.path)


def base_from_metadata(meta: dict[str, Any], state_dict: Mapping[str, Any] | None = None,
                       policy: GuidablePolicy | None = None) -> BaseCheckpoint:
    """The base stored inside a guidance checkpoint (no base file needed): its module around
    `policy` when given (already loaded), else one built from `meta["base"]` and `state_dict`'s
    `policy.*` entries (loaded leniently: the fine-tune's own parameters load after it)."""
    base_meta = dict(meta["base"])
    if isinstance(base_meta.get("class_path"), str):
        base_meta["class_path"] = current_class_path(base_meta["class_path"])
    where = meta.get("base_ckpt") or "<guidance checkpoint>"
    if policy is None:
        contents = CheckpointContents(base_meta, weights=policy_state(state_dict or {}))
        entry = policy_entry(contents.architecture, where)
        policy = build_policy(base_meta, entry.policy_class(), entry.config_class(), where)
        load_weights(policy, contents, where, strict=False)
    hparams = dict(meta.get("base_hparams") or {})
    loaded = LoadedPolicy(policy=policy, metadata=base_meta, hparams=hparams, path=str(where))
    return BaseCheckpoint(module=policy_module(loaded), metadata=base_meta, hparams=hparams,
                          epochs_trained=base_meta.get("epochs_trained"), path=meta.get("base_ckpt"))


def _jsonable(hparams: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in dict(hparams).items() if isinstance(v, str | int | float | bool | list | tuple | dict | type(None))}
