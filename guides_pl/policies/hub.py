"""`save_pretrained` / `from_pretrained` / `push_to_hub` for loaded policies, through huggingface_hub's
own `ModelHubMixin`.

A class mixes in :class:`PretrainedMixin` and says two things: what its checkpoint is
(:meth:`PretrainedMixin.hub_checkpoint`: the `guides_pl` metadata block, the hyper-parameters and the
module-style state dict) and how the one loader of its kind reads a folder back
(:meth:`PretrainedMixin.load_pretrained`). The base policy (:class:`guides_pl.policies.checkpoint.LoadedPolicy`)
and the GUIDES model (:class:`guides_pl.guidance.guided_model.GuidedModel`) do; the folder format is
:mod:`guides_pl.policies.hub_format`, the card :mod:`guides_pl.policies.model_card`. A repo id is
fetched into huggingface_hub's cache (`HF_ENDPOINT`, `HF_HUB_OFFLINE`, `HF_HOME` apply), never copied.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from huggingface_hub import ModelHubMixin

from guides_pl.policies.hub_format import HF_PREFIX, hub_snapshot, parse_hf_ref, write_pretrained
from guides_pl.policies.model_card import LIBRARY, TAGS, model_card


class PretrainedMixin(ModelHubMixin, library_name=LIBRARY, tags=list(TAGS), pipeline_tag="robotics"):
    """Hub saving and loading for a class that can say what its checkpoint holds.

    Subclasses implement :meth:`hub_checkpoint` and :meth:`load_pretrained`, and keep the card
    fields (:func:`guides_pl.policies.model_card.card_info`) in `card_info`.
    """

    card_info: dict[str, Any]

    def hub_checkpoint(self) -> tuple[Mapping[str, Any], Mapping[str, Any], Mapping[str, torch.Tensor]]:
        """(metadata block, hyper-parameters, state dict with `policy.*` / `aem.*` keys)."""
        raise NotImplementedError

    @classmethod
    def load_pretrained(cls, folder: Path, map_location: str | torch.device = "cpu") -> Any:
        """An instance from a pretrained folder, through the class's one loader."""
        raise NotImplementedError

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path: str | Path, *, revision: str | None = None,
                        **kwargs: Any) -> Any:
        """A pretrained folder, a Hub repo id `owner/repo` or `hf://owner/repo[@revision]`, loaded
        (keyword arguments as huggingface_hub's, plus `map_location`)."""
        ref = str(pretrained_model_name_or_path)
        if ref.startswith(HF_PREFIX):
            ref, at = parse_hf_ref(ref)
            revision = revision or at
        return super().from_pretrained(ref, revision=revision, **kwargs)

    def _save_pretrained(self, save_directory: Path) -> None:
        metadata, hparams, state_dict = self.hub_checkpoint()
        write_pretrained(save_directory, metadata, hparams, state_dict, card=getattr(self, "card_info", None))

    @classmethod
    def _from_pretrained(cls, *, model_id: str, revision: str | None, cache_dir: str | Path | None,
                         force_download: bool, local_files_only: bool, token: str | bool | None,
                         map_location: str | torch.device = "cpu", **_: Any) -> Any:
        if os.path.isdir(model_id):
            folder = Path(model_id)
        else:
            folder = hub_snapshot(model_id, revision, cache_dir=cache_dir,
                                  force_download=force_download, token=token, local_files_only=local_files_only)
        return cls.load_pretrained(folder, map_location)

    def generate_model_card(self, *args: Any, **kwargs: Any) -> Any:
        """The model card from `card_info` (task, data, epochs, zoo metrics with their command)."""
        return model_card(getattr(self, "card_info", None) or {}, type(self).__name__, type(self).__module__, **kwargs)


def module_state(prefix: str, module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """`module.state_dict()` with every key under `prefix` (e.g. "policy."), as a Lightning module's."""
    return {f"{prefix}{k}": v for k, v in module.state_dict().items()}
