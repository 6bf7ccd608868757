"""The guidance checkpoint's metadata block, ``checkpoint["guides_pl"]`` of a `GuidanceFinetune`.

``{"kind": "guidance", "format_version", "guidance", "inject_at", "trainable", "optimizer",
"base": <the base checkpoint's metadata>, "base_hparams", "base_ckpt", "schedule", "aem",
"text_encoder", "text_dim", "instruction_source", "instruction_field", "epochs_trained",
"epoch_definition", "env_args", "shape_meta", "task_descriptions", "architecture"}``:
everything :func:`guides_pl.guidance.loading.load_guidance_module` needs to rebuild the module
from the one file (the base's weights are in the state dict, its metadata here).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from guides_pl.policies.checkpoint_io import GUIDANCE_KIND, METADATA_KEY

KIND = GUIDANCE_KIND
FORMAT_VERSION = 1


def finetune_metadata(module: Any) -> dict[str, Any]:
    """The metadata dict (JSON-able) of a `GuidanceFinetune` (its hparams, base, schedule, AEM)."""
    hp = module.hparams
    base = module.base.metadata
    return {
        "kind": KIND, "format_version": FORMAT_VERSION, "guidance": hp["guidance"],
        "inject_at": module.policy.inject_at, "trainable": hp["trainable"], "optimizer": hp["optimizer"],
        "base": base, "base_hparams": module.base.hparams, "base_ckpt": module.base.path,
        "schedule": module.schedule.to_dict(), "aem": dict(module.aem_config), "text_encoder": hp["text_encoder"],
        "text_dim": module.text_dim, "instruction_source": hp["instruction_source"],
        "instruction_field": hp["instruction_field"], "epochs_trained": module.epochs_trained(),
        "epoch_definition": module.epoch_definition(), "env_args": base.get("env_args"),
        "shape_meta": base.get("shape_meta"), "task_descriptions": base.get("task_descriptions", []),
        "architecture": base.get("architecture"),
    }


def check_kind(meta: Mapping[str, Any]) -> None:
    """Raise ValueError unless `meta` is a guidance checkpoint's metadata block."""
    if meta.get("kind") != KIND:
        raise ValueError(f"not a guidance checkpoint: checkpoint['{METADATA_KEY}']['kind'] = {meta.get('kind')!r}")
