"""Glue to robomimic's observation encoders (`robomimic.models.obs_nets.ObservationEncoder`).

We do not re-implement robomimic's encoders: low-dim keys are flattened and concatenated, image
keys go through `VisualCore` (conv backbone, spatial softmax, linear) behind a `CropRandomizer`,
all built by robomimic from the `encoder_kwargs` produced here. Keeping robomimic's modules keeps
its checkpoints' parameter names, so its weights load onto ours one to one.

robomimic looks up each key's modality in a process-global table
(`ObsUtils.OBS_KEYS_TO_MODALITIES`); :func:`register_obs_modalities` adds our keys to it without
dropping keys that other users of robomimic in the same process registered.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence
from typing import Any

from guides_pl.data.schema import is_image_key


def split_modalities(shape_meta: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """(low_dim keys, rgb keys) in `shape_meta["obs"]` order; images are keys ending in
    `_image` or with a 3-d shape (unless `shape_meta["obs_modalities"]` says otherwise)."""
    mods = shape_meta.get("obs_modalities")
    if mods:
        rgb = [k for k in shape_meta["obs"] if k in set(mods.get("rgb", []))]
    else:
        rgb = [k for k, s in shape_meta["obs"].items() if is_image_key(k) or len(tuple(s)) == 3]
    low = [k for k in shape_meta["obs"] if k not in rgb]
    return low, rgb


def register_obs_modalities(low_dim: Sequence[str], rgb: Sequence[str]) -> None:
    """Make robomimic's global key → modality table know our keys (merging, not replacing)."""
    import robomimic.utils.obs_utils as ObsUtils

    mapping: dict[str, list[str]] = {m: list(ks) for m, ks in (ObsUtils.OBS_MODALITIES_TO_KEYS or {}).items()}
    ours = {**{k: "low_dim" for k in low_dim}, **{k: "rgb" for k in rgb}}
    for keys in mapping.values():
        keys[:] = [k for k in keys if k not in ours]
    for k, m in ours.items():
        mapping.setdefault(m, []).append(k)
    ObsUtils.initialize_obs_modality_mapping_from_dict(mapping)


def robomimic_obs_shapes(shape_meta: Mapping[str, Any]) -> OrderedDict[str, list[int]]:
    """Shapes as robomimic's networks expect them: images (C, H, W)."""
    _, rgb = split_modalities(shape_meta)
    out: OrderedDict[str, list[int]] = OrderedDict()
    for k, s in shape_meta["obs"].items():
        s = [int(x) for x in s]
        if k in rgb and len(s) == 3 and s[-1] in (1, 3) and s[0] not in (1, 3):
            s = [s[2], s[0], s[1]]  # HWC → CHW
        out[k] = s
    return out


def encoder_kwargs(config: Any, rgb_shapes: Sequence[Sequence[int]]) -> dict[str, dict[str, Any]]:
    """robomimic `encoder_kwargs` (per modality) for a :class:`BCTransformerConfig`.

    Args:
        rgb_shapes: (C, H, W) of each image key; used to size the crop when
            `config.rgb_crop_shape` is None (≈90% of the smallest image side, 76 for 84).
    """
    rgb: dict[str, Any] = {
        "core_class": "VisualCore",
        "core_kwargs": {
            "feature_dimension": config.rgb_feature_dimension,
            "backbone_class": config.rgb_backbone,
            "backbone_kwargs": dict(config.rgb_backbone_kwargs),
            "pool_class": config.rgb_pool,
            "pool_kwargs": dict(config.rgb_pool_kwargs),
        },
        "obs_randomizer_class": None,
        "obs_randomizer_kwargs": {},
    }
    if config.rgb_crop_randomizer and rgb_shapes:
        if config.rgb_crop_shape is not None:
            ch, cw = (int(x) for x in config.rgb_crop_shape)
        else:
            h = min(int(s[1]) for s in rgb_shapes)
            w = min(int(s[2]) for s in rgb_shapes)
            ch, cw = round(h * 76 / 84), round(w * 76 / 84)
        rgb["obs_randomizer_class"] = "CropRandomizer"
        rgb["obs_randomizer_kwargs"] = {
            "crop_height": ch, "crop_width": cw, "num_crops": config.rgb_num_crops, "pos_enc": False,
        }
    low_dim = {"core_class": None, "core_kwargs": {}, "obs_randomizer_class": None, "obs_randomizer_kwargs": {}}
    return {"low_dim": low_dim, "rgb": rgb}
