"""Guidance checkpoints out: a trained `GuidanceFinetune` rebuilt without a data module.

A guidance checkpoint (``checkpoint["guides_pl"]["kind"] == "guidance"``) carries the base
checkpoint's metadata and hyper-parameters, so the one file suffices; the base checkpoint need not
exist any more. The file is read and its policy built by the lightning-free loader
(:func:`guides_pl.guidance.guided_model.read_guidance_checkpoint`, `guided_model_from`); the
Lightning module here wraps that policy (base checkpoints are read by
:mod:`guides_pl.policies.base_checkpoint`).
"""

from __future__ import annotations

import inspect

import torch

from guides_pl.guidance.finetune import GuidanceFinetune
from guides_pl.guidance.guided_model import guided_model_from, read_guidance_checkpoint
from guides_pl.guidance.schedule import GuidanceSchedule
from guides_pl.policies.base_checkpoint import base_from_metadata
from guides_pl.policies.checkpoint_io import GUIDANCE_KIND, read_checkpoint_metadata


def is_guidance_checkpoint(path: str) -> bool:
    """True when `path` holds a `GuidanceFinetune` checkpoint."""
    return read_checkpoint_metadata(path).get("kind") == GUIDANCE_KIND


def load_guidance_module(ref: str, map_location: str | torch.device = "cpu") -> GuidanceFinetune:
    """A trained `GuidanceFinetune` from its checkpoint alone (ours or `zoo:NAME`), in eval mode."""
    ckpt = read_guidance_checkpoint(ref)
    model = guided_model_from(ckpt, with_aem=False)  # the module builds ψ_η itself, then loads it
    meta = ckpt.metadata
    base = base_from_metadata(meta, policy=model.policy)
    known = set(inspect.signature(GuidanceFinetune.__init__).parameters) - {"self", "_base"}
    # LightningCLI adds `_class_path` / `_instantiator`; only our own arguments are passed on.
    hp = {k: v for k, v in ckpt.hparams.items() if k in known}
    module = GuidanceFinetune(**{**hp, "base_ckpt": meta.get("base_ckpt") or ""}, _base=base)
    module.load_state_dict(ckpt.state_dict, strict=True)
    module.schedule = GuidanceSchedule.from_dict(meta["schedule"])
    module.loaded_metadata = meta
    return module.to(map_location).eval()
