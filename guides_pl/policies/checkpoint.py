"""The one base-policy loader: our `.ckpt`, robomimic's `model_epoch_*.pth` or `zoo:NAME`.

Every entry point (fit's `init_from` and `--ckpt_path`, the fine-tune's `base_ckpt`, evaluate,
experiments, the zoo) comes through here:

    file ──read_checkpoint──▶ dict ──checkpoint_contents──▶ metadata, hparams, weights
         ──registry──▶ plain policy (:func:`load_policy`, no Lightning)
         ──module class wraps it──▶ Lightning module (:func:`load_policy_module`)

Files are read once by :func:`guides_pl.policies.checkpoint_io.read_checkpoint`
(`weights_only=True`, URLs refused, `zoo:NAME` checksummed): no pickled code runs. The classes
come from :mod:`guides_pl.policies.registry` by the file's architecture name, never from a path
stored in the file. Importing this module imports no Lightning: rollout workers use
:func:`load_policy` (Lightning is imported only by :func:`policy_module`, through the module class).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from guides_pl.policies.checkpoint_build import (  # noqa: F401 - re-exported: init_from and the format check
    CheckpointContents,
    build_policy,
    check_obs_keys,
    checkpoint_contents,
    checkpoint_format,
    load_weights,
    load_weights_into,
)
from guides_pl.policies.checkpoint_io import (  # noqa: F401 - re-exported: the loader's errors and reader
    METADATA_KEY,
    CheckpointError,
    epoch_from_filename,
    local_checkpoint,
    read_checkpoint,
)
from guides_pl.policies.guidable import GuidablePolicy
from guides_pl.policies.hub import PretrainedMixin, module_state
from guides_pl.policies.model_card import card_info
from guides_pl.policies.registry import POLICIES, current_class_path, current_hparams, policy_entry

if TYPE_CHECKING:
    from guides_pl.policies.module import BasePolicyModule


@dataclass
class LoadedPolicy(PretrainedMixin):
    """A base policy loaded from a checkpoint, with what the checkpoint says about it.

    `save_pretrained(dir)` / `from_pretrained(dir | "owner/repo" | "hf://owner/repo")` /
    `push_to_hub(repo_id)` (huggingface_hub's `ModelHubMixin`) write and read it as safetensors +
    `config.json` + a model card; the folder loads wherever a checkpoint path does.

    Attributes:
        policy: the `GuidablePolicy`, in eval mode.
        metadata: the ``checkpoint["guides_pl"]`` block (a robomimic file's translated).
        hparams: the training module's hyper-parameters (optimizer, LR schedule, epoch).
        path: the local file it came from.
        card_info: what its model card says (`guides_pl.policies.model_card.card_info`).
    """

    policy: GuidablePolicy
    metadata: dict[str, Any] = field(default_factory=dict)
    hparams: dict[str, Any] = field(default_factory=dict)
    path: str = ""
    card_info: dict[str, Any] = field(default_factory=dict)

    def hub_checkpoint(self) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
        return self.metadata, self.hparams, module_state("policy.", self.policy)

    @classmethod
    def load_pretrained(cls, folder: Path, map_location: Any = "cpu") -> LoadedPolicy:
        return load_policy(folder, map_location)

    @property
    def architecture(self) -> str:
        return str(self.metadata.get("architecture"))

    @property
    def shape_meta(self) -> dict[str, Any]:
        return dict(self.metadata.get("shape_meta") or {})

    @property
    def epochs_trained(self) -> int | None:
        epochs = self.metadata.get("epochs_trained")
        return int(epochs) if epochs else None


def policy_from_contents(contents: CheckpointContents, path: str | Path) -> GuidablePolicy:
    """The plain policy of `contents`, built from the registry's classes, weights loaded strictly."""
    entry = policy_entry(contents.architecture, path)
    policy = build_policy(contents.metadata, entry.policy_class(), entry.config_class(), path)
    load_weights(policy, contents, path)
    return policy.eval()


def loaded_from_dict(
    ckpt: Mapping[str, Any],
    path: str | Path,
    obs_keys: Iterable[str] | None = None,
    architecture: str | None = None,
) -> LoadedPolicy:
    """:func:`load_policy` of a checkpoint dict already read from `path`."""
    contents = checkpoint_contents(ckpt, path)
    if isinstance(contents.metadata.get("class_path"), str):  # where the module class lives today
        contents.metadata["class_path"] = current_class_path(contents.metadata["class_path"])
    if architecture is not None and contents.architecture != architecture:
        raise CheckpointError(path, f"is a {contents.architecture!r} checkpoint, expected {architecture!r}")
    if obs_keys is not None:
        check_obs_keys(contents.metadata["shape_meta"]["obs"], obs_keys, path)
    policy = policy_from_contents(contents, path)
    return LoadedPolicy(policy=policy, metadata=contents.metadata, hparams=contents.hparams, path=str(path))


def load_policy(
    ref: str | Path,
    map_location: Any = "cpu",
    obs_keys: Iterable[str] | None = None,
    architecture: str | None = None,
) -> LoadedPolicy:
    """The base policy of our `.ckpt`, a robomimic `.pth` or `zoo:NAME`, in eval mode, no Lightning.

    Args:
        ref: checkpoint file, `zoo:NAME`, a `save_pretrained` folder or `hf://owner/repo[@revision]`.
        map_location: as for `torch.load`.
        obs_keys: if given, every key must be one the checkpoint was trained on (clear error
            otherwise); keys the policy needs but that are not listed are reported too.
        architecture: if given, the checkpoint must be of this architecture.
    """
    path = local_checkpoint(ref)
    ckpt = read_checkpoint(path, map_location)
    loaded = loaded_from_dict(ckpt, path, obs_keys, architecture)
    loaded.card_info = card_info(ckpt, str(ref))
    return loaded


def policy_module(loaded: LoadedPolicy) -> BasePolicyModule:
    """The registered Lightning module of `loaded`'s architecture, wrapping its policy (shared)."""
    module_class = policy_entry(loaded.architecture, loaded.path).module_class()
    return module_class.wrap(loaded.policy, loaded.metadata, loaded.hparams).eval()


def load_policy_module(
    path: str | Path,
    map_location: Any = "cpu",
    obs_keys: Iterable[str] | None = None,
    architecture: str | None = None,
) -> BasePolicyModule:
    """:func:`load_policy` wrapped in its Lightning module (eval mode)."""
    return policy_module(load_policy(path, map_location, obs_keys, architecture))


def resume_hparams(path: str | Path) -> dict[str, Any]:
    """The `hyper_parameters` a `--ckpt_path` resume restores, old class paths mapped to the
    current ones (:func:`guides_pl.policies.registry.current_hparams`).

    Raises:
        CheckpointError: a robomimic checkpoint (it has no Lightning training state to resume:
            it starts a run through `init_from` / `base_ckpt`), or a file that is not a checkpoint.
    """
    ckpt = read_checkpoint(path, mmap=True)
    if checkpoint_format(ckpt) == "robomimic":
        raise CheckpointError(
            path, "is a robomimic checkpoint, which --ckpt_path cannot resume (it holds no Lightning training "
            "state); start from it with --model.init_from (fit) or base_ckpt (a GUIDES fine-tune)"
        )
    return current_hparams(dict(ckpt.get("hyper_parameters") or {}))


def wandb_run_id(path: str | Path) -> str | None:
    """The wandb run id stored in our checkpoint (None for robomimic's or when absent).

    Lightning creates logger experiments before any checkpoint hook runs, so to keep logging
    into the same run on `--ckpt_path` resume, pass this as `WandbLogger(id=..., resume="allow")`
    when building the trainer (the CLI does it from `--ckpt_path`)."""
    ckpt = read_checkpoint(path, mmap=True)
    meta = ckpt.get(METADATA_KEY) or {}
    run_id = meta.get("wandb_run_id") if isinstance(meta, Mapping) else None
    return str(run_id) if run_id else None


__all__ = ["POLICIES", "LoadedPolicy", "CheckpointError", "load_policy", "load_policy_module", "policy_module",
           "loaded_from_dict", "resume_hparams", "wandb_run_id",
           "load_weights_into"]
