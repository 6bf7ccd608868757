"""Base checkpoints in, guidance checkpoints out: loading both without a data module.

A guidance checkpoint (``checkpoint["guides_pl"]["kind"] == "guidance"``) carries the base
checkpoint's metadata and hyper-parameters, so :func:`load_guidance_module` rebuilds the policy,
ψ_η and the schedule from the one file; the base checkpoint need not exist any more.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from guides_pl.guidance.finetune import GuidanceFinetune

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


def _load_raw(path: str) -> dict[str, Any]:
    """The project's one checkpoint reader (weights only, URLs refused), memory-mapped."""
    from guides_pl.policies.checkpoint_io import read_checkpoint

    return read_checkpoint(path, mmap=True)


def _robomimic_epochs(path: str, ckpt: dict[str, Any]) -> int | None:
    from guides_pl.policies.checkpoint_io import epoch_from_filename

    epoch = epoch_from_filename(path)
    if epoch is not None:
        return epoch
    cfg = ckpt.get("config")
    if isinstance(cfg, str):
        import json

        cfg = json.loads(cfg)
    if isinstance(cfg, dict):
        return cfg.get("train", {}).get("num_epochs")
    return None


def _jsonable_hparams(module: Any) -> dict[str, Any]:
    hp = getattr(module, "hparams", {}) or {}
    return {k: v for k, v in dict(hp).items() if isinstance(v, str | int | float | bool | list | tuple | dict | type(None))}


def read_base_checkpoint(ref: str) -> BaseCheckpoint:
    """Load a base policy checkpoint: our `.ckpt`, robomimic `model_epoch_*.pth`, or `zoo:NAME`.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is a guidance checkpoint (fine-tune from its base instead).
    """
    from guides_pl.policies.checkpoint import policy_module_from_dict
    from guides_pl.policies.checkpoint_io import local_checkpoint

    path = str(local_checkpoint(ref))
    raw = _load_raw(path)
    meta = raw.get("guides_pl")
    if isinstance(meta, dict) and meta.get("kind") == "guidance":
        raise ValueError(
            f"{path}: is a guidance checkpoint (checkpoint['guides_pl']['kind'] = 'guidance'); pass its base "
            f"checkpoint {meta.get('base_ckpt')!r} as base_ckpt, or resume it with --ckpt_path"
        )
    module = policy_module_from_dict(raw, path)  # the file is read once
    if isinstance(meta, dict):
        epochs = meta.get("epochs_trained")
    else:  # robomimic
        epochs = _robomimic_epochs(path, raw)
    del raw
    metadata = dict(meta) if isinstance(meta, dict) else dict(module.metadata())
    metadata["epochs_trained"] = epochs
    return BaseCheckpoint(module=module, metadata=metadata, hparams=_jsonable_hparams(module),
                          epochs_trained=int(epochs) if epochs else None, path=str(path))


def base_from_metadata(meta: dict[str, Any], state_dict: dict[str, Any]) -> BaseCheckpoint:
    """Rebuild the base module stored inside a guidance checkpoint (no base file needed)."""
    from guides_pl.policies.checkpoint import module_class

    base_meta = meta["base"]
    # The class comes from the registry by architecture name, never from a path stored in the file.
    cls = module_class(str(base_meta.get("architecture")), meta.get("base_ckpt") or "<guidance checkpoint>")
    policy_sd = {k: v for k, v in state_dict.items() if k.startswith("policy.")}
    module = cls.from_checkpoint_dict(
        {"guides_pl": base_meta, "hyper_parameters": meta.get("base_hparams") or {}, "state_dict": policy_sd},
        strict=False,
    )
    return BaseCheckpoint(module=module, metadata=dict(base_meta), hparams=dict(meta.get("base_hparams") or {}),
                          epochs_trained=base_meta.get("epochs_trained"), path=meta.get("base_ckpt"))


def is_guidance_checkpoint(path: str) -> bool:
    """True when `path` holds a `GuidanceFinetune` checkpoint."""
    meta = _load_raw(path).get("guides_pl")
    return isinstance(meta, dict) and meta.get("kind") == "guidance"


def load_guidance_module(ref: str, map_location: str | torch.device = "cpu") -> GuidanceFinetune:
    """A trained `GuidanceFinetune` from its checkpoint alone (ours or `zoo:NAME`), in eval mode."""
    from guides_pl.guidance.finetune import KIND, GuidanceFinetune
    from guides_pl.guidance.schedule import GuidanceSchedule
    from guides_pl.policies.checkpoint_io import local_checkpoint

    path = str(local_checkpoint(ref))
    ckpt = _load_raw(path)
    meta = ckpt.get("guides_pl")
    if not isinstance(meta, dict) or meta.get("kind") != KIND:
        kind = meta.get("kind") if isinstance(meta, dict) else None
        raise ValueError(f"{path}: not a guidance checkpoint (checkpoint['guides_pl']['kind'] = {kind!r})")
    state_dict = ckpt["state_dict"]
    base = base_from_metadata(meta, state_dict)
    import inspect

    known = set(inspect.signature(GuidanceFinetune.__init__).parameters) - {"self", "_base"}
    # LightningCLI adds `_class_path` / `_instantiator`; only our own arguments are passed on.
    hp = {k: v for k, v in (ckpt.get("hyper_parameters") or {}).items() if k in known}
    module = GuidanceFinetune(**{**hp, "base_ckpt": meta.get("base_ckpt") or ""}, _base=base)
    module.load_state_dict(state_dict, strict=True)
    module.schedule = GuidanceSchedule.from_dict(meta["schedule"])
    module.loaded_metadata = meta
    return module.to(map_location).eval()
