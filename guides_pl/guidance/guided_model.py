"""What a guided rollout needs from a `GuidanceFinetune` checkpoint, loaded without Lightning.

A guided rollout reads the policy (with its `inject_at`), ψ_η (the AEM; None for the control arm),
the name of the frozen text encoder, the instruction field and the base's metadata (shape_meta,
env_args, task descriptions). :func:`load_guided_model` rebuilds exactly these from the checkpoint's
`guides_pl` block (base policy from the policy registry, injection point, text encoder, AEM, then
the weights, strictly) without importing Lightning: a rollout worker never does. It is also the
first half of `guidance.loading.load_guidance_module`, whose Lightning module wraps this policy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from guides_pl.guidance.aem import AuxiliaryEncodingModule
from guides_pl.guidance.text_encoder import DEFAULT_TEXT_ENCODER, TextEncoder, get_text_encoder
from guides_pl.policies.checkpoint_build import CheckpointContents, build_policy, load_weights, policy_state
from guides_pl.policies.checkpoint_io import (
    GUIDANCE_KIND,
    METADATA_KEY,
    CheckpointError,
    local_checkpoint,
    read_checkpoint,
)
from guides_pl.policies.guidable import GuidablePolicy
from guides_pl.policies.hub import PretrainedMixin, module_state
from guides_pl.policies.model_card import card_info
from guides_pl.policies.registry import policy_entry

_AEM_PREFIX = "aem."


@dataclass
class GuidedModel(PretrainedMixin):
    """A trained GUIDES (or control-arm) model for inference.

    `save_pretrained(dir)` / `from_pretrained(dir | "owner/repo" | "hf://owner/repo")` /
    `push_to_hub(repo_id)` (huggingface_hub's `ModelHubMixin`) write and read it, AEM and guidance
    settings included, as safetensors + `config.json` + a model card; the folder loads wherever a
    guidance checkpoint path does (`load_guidance_module`, `evaluate --ckpt`).

    Attributes:
        policy: the `GuidablePolicy` (φ, D), eval mode, at the fine-tune's injection point.
        aem: ψ_η; None for the control arm (no guidance).
        text_encoder_name: the frozen sentence encoder ψ reads.
        instruction_field: "next_action" or "condition" (what the instruction source answers).
        metadata: the base checkpoint's `guides_pl` block (shape_meta, env_args, task_descriptions).
        path: the checkpoint file (informational).
        guidance_metadata: the checkpoint's whole `guides_pl` block (AEM, schedule, injection
            point, instruction source; what `save_pretrained` writes).
        hparams: the fine-tune's hyper-parameters.
        card_info: what its model card says (`guides_pl.policies.model_card.card_info`).
        source_module: the in-memory `GuidanceFinetune` of :meth:`from_module` (its metadata is
            taken when saved).
    """

    policy: GuidablePolicy
    aem: AuxiliaryEncodingModule | None
    text_encoder_name: str = DEFAULT_TEXT_ENCODER
    instruction_field: str = "next_action"
    metadata: dict[str, Any] = field(default_factory=dict)
    path: str = ""
    guidance_metadata: dict[str, Any] = field(default_factory=dict)
    hparams: dict[str, Any] = field(default_factory=dict)
    card_info: dict[str, Any] = field(default_factory=dict)
    source_module: Any = field(default=None, repr=False, compare=False)

    @classmethod
    def from_module(cls, module: Any) -> GuidedModel:
        """The same parts of an in-memory `GuidanceFinetune` (shared, not copied)."""
        return cls(policy=module.policy, aem=module.aem, text_encoder_name=module.hparams["text_encoder"],
                   instruction_field=module.hparams["instruction_field"], metadata=dict(module.base.metadata),
                   path=str(module.hparams.get("base_ckpt") or ""), source_module=module)

    def hub_checkpoint(self) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
        meta, hparams = self.guidance_metadata, self.hparams
        if self.source_module is not None:
            from guides_pl.guidance.finetune_checkpoint import finetune_metadata

            meta, hparams = finetune_metadata(self.source_module), dict(self.source_module.hparams)
        if not meta:
            raise ValueError("this GuidedModel holds no guidance metadata to save; build it with load_guided_model "
                             "or GuidedModel.from_module")
        state = module_state("policy.", self.policy)
        if self.aem is not None:
            state.update(module_state(_AEM_PREFIX, self.aem))
        return meta, hparams, state

    @classmethod
    def load_pretrained(cls, folder: Any, map_location: str | torch.device = "cpu") -> GuidedModel:
        return load_guided_model(str(folder), map_location)

    @property
    def text_encoder(self) -> TextEncoder:
        """The process-wide cached encoder (`get_text_encoder`), as `GuidanceFinetune.text_encoder`."""
        return get_text_encoder(self.text_encoder_name)

    def guidance_for(self, tasks: Sequence[str], instructions: Sequence[str]) -> Tensor | None:
        """g (B, D) for (task, instruction) pairs: text encoder → ψ_η; None for the control arm."""
        if self.aem is None:
            return None
        return self.aem.embed_texts(self.text_encoder, tasks, instructions)

    def to(self, device: str | torch.device) -> GuidedModel:
        self.policy.to(device)
        if self.aem is not None:
            self.aem.to(device)
        return self

    def eval(self) -> GuidedModel:
        self.policy.eval()
        if self.aem is not None:
            self.aem.eval()
        return self


@dataclass
class GuidanceCheckpoint:
    """A `GuidanceFinetune` checkpoint, read once and checked: its `guides_pl` block, its
    hyper-parameters and its state dict (`policy.*`, `aem.*`)."""

    metadata: dict[str, Any]
    hparams: dict[str, Any]
    state_dict: Mapping[str, Any]
    path: str
    card: dict[str, Any] = field(default_factory=dict)

    @property
    def guidance(self) -> str:
        return str(self.metadata.get("guidance", self.hparams.get("guidance", "aem")))


def read_guidance_checkpoint(ref: str) -> GuidanceCheckpoint:
    """The one reader of guidance checkpoints (ours, `zoo:NAME`, a `save_pretrained` folder or
    `hf://owner/repo`, through `read_checkpoint`: weights only, other URLs refused); a `CheckpointError` names the file and field of what is wrong."""
    path = local_checkpoint(ref)
    ckpt = read_checkpoint(path, mmap=True)
    meta = ckpt.get(METADATA_KEY)
    if not isinstance(meta, Mapping) or meta.get("kind") != GUIDANCE_KIND:
        kind = meta.get("kind") if isinstance(meta, Mapping) else None
        raise CheckpointError(path, f"is not a guidance checkpoint (field '{METADATA_KEY}.kind' is {kind!r}, "
                              f"not {GUIDANCE_KIND!r})")
    for name in ("base", "aem"):
        if not isinstance(meta.get(name), Mapping):
            raise CheckpointError(path, f"field '{METADATA_KEY}.{name}' is missing or not a dict")
    if not isinstance(ckpt.get("state_dict"), Mapping):
        raise CheckpointError(path, "field 'state_dict' is missing")
    state_dict = ckpt["state_dict"]
    unknown = sorted({k.split(".")[0] for k in state_dict} - {"policy", "aem"})
    if unknown:
        raise CheckpointError(path, f"field 'state_dict' has entries under {unknown}, beyond 'policy.*' and 'aem.*'")
    return GuidanceCheckpoint(dict(meta), dict(ckpt.get("hyper_parameters") or {}), state_dict, str(path),
                              card=card_info(ckpt, str(ref)))


def guided_model_from(ckpt: GuidanceCheckpoint, with_aem: bool = True) -> GuidedModel:
    """The :class:`GuidedModel` of a read guidance checkpoint: the base policy built by the
    registry's classes, moved to its injection point, then ψ_η (unless `with_aem` is False: the
    Lightning module builds its own) and the weights, strictly."""
    meta, hp, state_dict, path = ckpt.metadata, ckpt.hparams, ckpt.state_dict, ckpt.path
    contents = CheckpointContents(dict(meta["base"]), weights=policy_state(state_dict))
    entry = policy_entry(str(meta["base"].get("architecture")), path)
    policy = build_policy(meta["base"], entry.policy_class(), entry.config_class(), path)
    # Before the weights: the point may add D's own parameters (zero-initialised, then loaded).
    policy.set_inject_at(meta.get("inject_at", hp.get("inject_at")))
    model = GuidedModel(policy=policy, aem=None,
                        text_encoder_name=str(meta.get("text_encoder") or hp.get("text_encoder") or DEFAULT_TEXT_ENCODER),
                        instruction_field=str(meta.get("instruction_field") or hp.get("instruction_field") or "next_action"),
                        metadata=dict(meta["base"]), path=path, guidance_metadata=dict(meta), hparams=dict(hp),
                        card_info=dict(ckpt.card))
    if ckpt.guidance == "aem":
        if with_aem:
            text_dim = int(model.text_encoder.dim)  # loaded now, as the fine-tune's constructor does
            model.aem = AuxiliaryEncodingModule(text_dim, policy.latent_dim, **dict(meta["aem"]))
            aem_state = {k[len(_AEM_PREFIX):]: v for k, v in state_dict.items() if k.startswith(_AEM_PREFIX)}
            try:
                model.aem.load_state_dict(aem_state, strict=True)
            except RuntimeError as err:
                raise CheckpointError(path, f"ψ_η's weights do not fit the AEM its '{METADATA_KEY}.aem' describes: "
                                      f"{err}") from err
    elif any(k.startswith(_AEM_PREFIX) for k in state_dict):
        raise CheckpointError(path, f"field '{METADATA_KEY}.guidance' is {ckpt.guidance!r} but 'state_dict' holds "
                              "'aem.*' weights")
    load_weights(policy, contents, path)
    return model


def load_guided_model(ref: str, map_location: str | torch.device = "cpu") -> GuidedModel:
    """A `GuidanceFinetune` checkpoint (ours or `zoo:NAME`) as a :class:`GuidedModel`, eval mode.

    Same weights as `guides_pl.guidance.loading.load_guidance_module(ref)` (policy and ψ_η, loaded
    strictly; that module wraps this policy), without Lightning."""
    return guided_model_from(read_guidance_checkpoint(ref)).to(map_location).eval()
