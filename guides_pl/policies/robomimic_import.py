"""Bring a robomimic 0.3 BC-Transformer-GMM checkpoint (`model_epoch_*.pth`) into guides-pl.

robomimic saves ``{"model": nets.state_dict(), "config": json, "algo_name", "env_metadata",
"shape_metadata", "obs_normalization_stats"?}``. Our :class:`BCTransformerPolicy` holds the
very same `TransformerGMMActorNetwork`, so the import is a config translation plus a key prefix
(``policy.*`` → ``policy.net.*``). Normalization follows robomimic: observations z-scored with the
checkpoint's statistics when it was trained with `hdf5_normalize_obs`, actions untouched. The run's
training settings come along (its epoch of `epoch_every_n_steps` steps, the epochs the file
trained, Adam/AdamW and its LR schedule), so a fine-tune counts E and E_η in the base's own unit.
See docs/robomimic.md.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from guides_pl.policies.checkpoint_io import BASE_POLICY_KIND, CheckpointError, epoch_from_filename
from guides_pl.policies.configuration_bc_transformer import BCTransformerConfig
from guides_pl.policies.epochs import epoch_definition
from guides_pl.policies.normalizer import Normalizer

ROBOMIMIC_KEYS = ("model", "config", "algo_name", "shape_metadata")
_PREFIX = "policy."


def is_robomimic_checkpoint(ckpt: Mapping[str, Any]) -> bool:
    return all(k in ckpt for k in ROBOMIMIC_KEYS)


def _robomimic_config(ckpt: Mapping[str, Any], path: Path) -> dict[str, Any]:
    cfg = ckpt["config"]
    if isinstance(cfg, str):
        try:
            cfg = json.loads(cfg)
        except json.JSONDecodeError as err:
            raise CheckpointError(path, f"field 'config' is not valid JSON ({err})") from err
    if not isinstance(cfg, Mapping):
        raise CheckpointError(path, "field 'config' is neither a JSON string nor a dict")
    return dict(cfg)


def config_from_robomimic(cfg: Mapping[str, Any], path: str | Path = "<checkpoint>") -> BCTransformerConfig:
    """Translate robomimic's config tree into a :class:`BCTransformerConfig`.

    Raises :class:`CheckpointError` for any other algorithm (BC-RNN, plain BC, diffusion, ...)."""
    algo_name = cfg.get("algo_name")
    algo = cfg.get("algo", {})
    tr, gmm = algo.get("transformer", {}), algo.get("gmm", {})
    if algo_name != "bc" or not tr.get("enabled"):
        kind = "BC-RNN" if algo.get("rnn", {}).get("enabled") else algo_name
        raise CheckpointError(
            path, f"is a robomimic {kind!r} checkpoint (config.algo.transformer.enabled is false); only BC-Transformer-GMM "
            "checkpoints can be imported as a BC-Transformer"
        )
    if not gmm.get("enabled"):
        raise CheckpointError(path, "robomimic BC-Transformer without GMM head (config.algo.gmm.enabled false) is not supported")
    rgb = cfg.get("observation", {}).get("encoder", {}).get("rgb", {})
    core = rgb.get("core_kwargs") or {}
    if rgb.get("core_class") not in (None, "VisualCore"):
        raise CheckpointError(path, f"rgb encoder core_class {rgb.get('core_class')!r} is not supported (VisualCore only)")
    crop = rgb.get("obs_randomizer_kwargs") or {}
    use_crop = rgb.get("obs_randomizer_class") == "CropRandomizer"
    if rgb.get("obs_randomizer_class") not in (None, "CropRandomizer"):
        raise CheckpointError(path, f"rgb obs_randomizer_class {rgb.get('obs_randomizer_class')!r} is not supported")
    frame_stack = int(cfg.get("train", {}).get("frame_stack", tr.get("context_length", 10)))
    defaults = BCTransformerConfig(embed_dim=int(tr.get("embed_dim", 512)), num_heads=int(tr.get("num_heads", 8)))
    return BCTransformerConfig(
        context_length=int(tr.get("context_length", frame_stack)),
        embed_dim=int(tr.get("embed_dim", 512)),
        num_layers=int(tr.get("num_layers", 6)),
        num_heads=int(tr.get("num_heads", 8)),
        emb_dropout=float(tr.get("emb_dropout", 0.1)),
        attn_dropout=float(tr.get("attn_dropout", 0.1)),
        block_output_dropout=float(tr.get("block_output_dropout", 0.1)),
        sinusoidal_embedding=bool(tr.get("sinusoidal_embedding", False)),
        activation=str(tr.get("activation", "gelu")),
        nn_parameter_for_timesteps=bool(tr.get("nn_parameter_for_timesteps", True)),
        supervise_all_steps=bool(tr.get("supervise_all_steps", False)),
        gmm_num_modes=int(gmm.get("num_modes", 5)),
        gmm_min_std=float(gmm.get("min_std", 1e-4)),
        gmm_std_activation=str(gmm.get("std_activation", "softplus")),
        gmm_low_noise_eval=bool(gmm.get("low_noise_eval", True)),
        rgb_feature_dimension=int(core.get("feature_dimension", defaults.rgb_feature_dimension)),
        rgb_backbone=str(core.get("backbone_class", defaults.rgb_backbone)),
        rgb_backbone_kwargs=dict(core.get("backbone_kwargs") or defaults.rgb_backbone_kwargs),
        rgb_pool=str(core.get("pool_class", defaults.rgb_pool)),
        rgb_pool_kwargs=dict(core.get("pool_kwargs") or defaults.rgb_pool_kwargs),
        rgb_crop_randomizer=use_crop,
        rgb_crop_shape=[int(crop["crop_height"]), int(crop["crop_width"])] if use_crop else None,
        rgb_num_crops=int(crop.get("num_crops", 1)) if use_crop else 1,
        obs_normalization="gaussian" if cfg.get("train", {}).get("hdf5_normalize_obs") else "identity",
        action_normalization="identity",
    )


def shape_meta_from_robomimic(ckpt: Mapping[str, Any], cfg: Mapping[str, Any], path: Path) -> dict[str, Any]:
    """Our shape_meta in robomimic's key order (the order its encoder concatenates features in)."""
    sm = ckpt["shape_metadata"]
    try:
        shapes = {str(k): [int(x) for x in v] for k, v in sm["all_shapes"].items()}
        action_dim = int(sm["ac_dim"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(path, f"field 'shape_metadata' lacks 'all_shapes'/'ac_dim' ({err})") from err
    mods = cfg.get("observation", {}).get("modalities", {}).get("obs", {})
    used = [k for keys in mods.values() for k in keys]
    shapes = {k: v for k, v in shapes.items() if k in used} if used else shapes
    unsupported = [m for m, keys in mods.items() if keys and m not in ("low_dim", "rgb")]
    if unsupported:
        raise CheckpointError(path, f"observation modalities {unsupported} are not supported (low_dim and rgb only)")
    return {
        "obs": shapes,
        "action_dim": action_dim,
        "obs_modalities": {"low_dim": [k for k in mods.get("low_dim", []) if k in shapes],
                           "rgb": [k for k in mods.get("rgb", []) if k in shapes]},
    }


def normalizer_from_robomimic(ckpt: Mapping[str, Any], shape_meta: Mapping[str, Any], path: Path) -> Normalizer:
    stats = ckpt.get("obs_normalization_stats")
    if not stats:
        return Normalizer.identity(shape_meta)
    obs = {}
    for k, st in stats.items():
        if k not in shape_meta["obs"] or k in shape_meta["obs_modalities"]["rgb"]:
            continue
        try:
            obs[k] = {"mean": st["mean"], "std": st["std"]}
        except (KeyError, TypeError) as err:
            raise CheckpointError(path, f"obs_normalization_stats[{k!r}] lacks mean/std") from err
    return Normalizer.from_stats({"obs": obs}, shape_meta, obs_mode="gaussian", action_mode="identity")


def training_settings(cfg: Mapping[str, Any], path: str | Path = "<checkpoint>") -> dict[str, Any]:
    """The training module's hyper-parameters the robomimic run trained with: its epoch
    (`experiment.epoch_every_n_steps`; None = one pass over the data, as robomimic reads it), its
    optimizer (`algo.optim_params.policy`: Adam or AdamW, `learning_rate.initial`,
    `regularization.L2`) and its per-epoch LR schedule (`multistep` at `epoch_schedule` times
    `decay_factor`, or `linear` to `decay_factor` over `epoch_schedule[0]` epochs)."""
    steps = cfg.get("experiment", {}).get("epoch_every_n_steps", 100)
    optim = cfg.get("algo", {}).get("optim_params", {}).get("policy", {})
    lr = optim.get("learning_rate", {})
    kind = str(optim.get("optimizer_type", "adam"))
    if kind not in ("adam", "adamw"):
        raise CheckpointError(path, f"field 'config.algo.optim_params.policy.optimizer_type' is {kind!r}; "
                              "robomimic 0.3 has 'adam' and 'adamw'")
    schedule = [int(e) for e in lr.get("epoch_schedule") or []]
    sched_type = str(lr.get("scheduler_type", "multistep"))
    if schedule and sched_type not in ("multistep", "linear"):
        raise CheckpointError(path, f"field 'config.algo.optim_params.policy.learning_rate.scheduler_type' is "
                              f"{sched_type!r}; robomimic 0.3 has 'multistep' and 'linear'")
    return {
        "optimizer": kind,
        "lr": float(lr.get("initial", 1e-4)),
        "weight_decay": float(optim.get("regularization", {}).get("L2", 0.0)),
        "betas": [0.9, 0.999],  # torch's defaults: robomimic passes none
        "lr_scheduler": None if not schedule else ("multistep" if sched_type == "multistep" else "linear_epochs"),
        "lr_milestones": schedule,
        "lr_decay_factor": float(lr.get("decay_factor", 0.1)),
        "lr_warmup_steps": 0,
        "epoch_every_n_steps": None if steps is None else int(steps),
    }


def robomimic_epochs(cfg: Mapping[str, Any], path: str | Path) -> int | None:
    """The epochs the file's weights trained: `model_epoch_N.pth` says N (robomimic names its
    checkpoints so); otherwise the run's `train.num_epochs`."""
    epoch = epoch_from_filename(path)
    if epoch is not None:
        return epoch
    n = cfg.get("train", {}).get("num_epochs")
    return int(n) if n else None


def contents_from_robomimic(ckpt: Mapping[str, Any], path: Path) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """A robomimic checkpoint as ``(metadata, hparams, weights)``: our `guides_pl` block (what
    `BasePolicyModule.metadata` would write for the same policy and training run), the training
    module's hyper-parameters (:func:`training_settings`) and the weights of our policy's `net`
    (the very `TransformerGMMActorNetwork`: ``policy.*`` → ``net.*``)."""
    cfg = _robomimic_config(ckpt, path)
    config = config_from_robomimic(cfg, path)
    shape_meta = shape_meta_from_robomimic(ckpt, cfg, path)
    normalizer = normalizer_from_robomimic(ckpt, shape_meta, path)
    weights = ckpt["model"]
    if not isinstance(weights, Mapping) or not all(str(k).startswith(_PREFIX) for k in weights):
        raise CheckpointError(path, "field 'model' is not a robomimic nets state_dict with 'policy.*' entries")
    hparams = training_settings(cfg, path)
    steps = hparams["epoch_every_n_steps"]
    epochs = robomimic_epochs(cfg, path)
    env_meta = ckpt.get("env_metadata") or None
    meta = {
        "kind": BASE_POLICY_KIND, "architecture": "bc_transformer", "config": dataclasses.asdict(config),
        "shape_meta": shape_meta, "normalization": normalizer.to_dict(),
        "env_args": dict(env_meta) if env_meta else None, "task_descriptions": _task_descriptions(env_meta),
        "epochs_trained": epochs, "epoch_definition": epoch_definition(steps),
        "global_step": (epochs or 0) * steps if steps else 0, "wandb_run_id": None,
        "source": {"format": "robomimic", "path": str(path), "epoch": epoch_from_filename(path)},
    }
    return meta, hparams, {k[len(_PREFIX):]: v for k, v in weights.items()}


def _task_descriptions(env_meta: Mapping[str, Any] | None) -> list[str]:
    if not env_meta or not env_meta.get("env_name"):
        return []
    from guides_pl.data.tasks import task_description

    try:
        return [task_description(env_meta["env_name"])]
    except (KeyError, ValueError):
        return []
