"""Guidance checkpoints out: a trained `GuidanceFinetune` rebuilt without a data module.

A guidance checkpoint (``checkpoint["guides_pl"]["kind"] == "guidance"``) carries the base
checkpoint's metadata and hyper-parameters, so :func:`load_guidance_module` rebuilds the policy,
ψ_η and the schedule from the one file; the base checkpoint need not exist any more (base
checkpoints are read by :mod:`guides_pl.policies.base_checkpoint`).
"""

from __future__ import annotations

import inspect

import torch

from guides_pl.guidance.finetune import GuidanceFinetune
from guides_pl.guidance.finetune_checkpoint import KIND
from guides_pl.guidance.schedule import GuidanceSchedule
from guides_pl.policies.base_checkpoint import base_from_metadata, load_raw
from guides_pl.policies.checkpoint_io import METADATA_KEY, local_checkpoint


def is_guidance_checkpoint(path: str) -> bool:
    """True when `path` holds a `GuidanceFinetune` checkpoint."""
    meta = load_raw(path).get(METADATA_KEY)
    return isinstance(meta, dict) and meta.get("kind") == KIND


def load_guidance_module(ref: str, map_location: str | torch.device = "cpu") -> GuidanceFinetune:
    """A trained `GuidanceFinetune` from its checkpoint alone (ours or `zoo:NAME`), in eval mode."""
    path = str(local_checkpoint(ref))
    ckpt = load_raw(path)
    meta = ckpt.get(METADATA_KEY)
    if not isinstance(meta, dict) or meta.get("kind") != KIND:
        kind = meta.get("kind") if isinstance(meta, dict) else None
        raise ValueError(f"{path}: not a guidance checkpoint (checkpoint['guides_pl']['kind'] = {kind!r})")
    state_dict = ckpt["state_dict"]
    base = base_from_metadata(meta, state_dict)
    known = set(inspect.signature(GuidanceFinetune.__init__).parameters) - {"self", "_base"}
    # LightningCLI adds `_class_path` / `_instantiator`; only our own arguments are passed on.
    hp = {k: v for k, v in (ckpt.get("hyper_parameters") or {}).items() if k in known}
    module = GuidanceFinetune(**{**hp, "base_ckpt": meta.get("base_ckpt") or ""}, _base=base)
    module.load_state_dict(state_dict, strict=True)
    module.schedule = GuidanceSchedule.from_dict(meta["schedule"])
    module.loaded_metadata = meta
    return module.to(map_location).eval()
