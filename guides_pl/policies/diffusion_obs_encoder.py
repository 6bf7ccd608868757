"""φ of Diffusion Policy (Chi et al. 2023): observation frames → per-frame latents (B, T, D).

The paper's encoder: low-dim keys concatenated as they are, each camera through robomimic's
`VisualCore` (ResNet-18 or a shallow conv, spatial softmax, linear) behind a `CropRandomizer`,
BatchNorm replaced by GroupNorm; optionally an MLP to a chosen width D.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor, nn

from guides_pl.data.schema import is_image_key
from guides_pl.policies.configuration_diffusion import DiffusionConfig
from guides_pl.policies.guidable import ObsDict


def _is_image(key: str, shape: tuple[int, ...]) -> bool:
    return is_image_key(key) or len(shape) == 3


def _batchnorm_to_groupnorm(module: nn.Module) -> None:
    """Replace every BatchNorm2d by GroupNorm(C // 16, C) in place (Chi et al.: BN and EMA do not mix)."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, nn.GroupNorm(max(1, child.num_features // 16), child.num_features))
        else:
            _batchnorm_to_groupnorm(child)


class DiffusionObsEncoder(nn.Module):
    """φ: normalized observations {key: (B, T, *shape)} → per-frame latent (B, T, D).

    Low-dim keys are flattened and concatenated as they are (the paper's choice); each camera gets
    robomimic's `VisualCore` (backbone + spatial softmax + linear) behind a `CropRandomizer`
    (random crop in training, centre crop in eval). With `config.latent_dim` an MLP maps the
    concatenation to D = latent_dim.
    """

    def __init__(self, config: DiffusionConfig, shape_meta: Mapping[str, Any]) -> None:
        super().__init__()
        all_shapes = {k: tuple(int(s) for s in v) for k, v in shape_meta["obs"].items()}
        keys = list(config.obs_keys) if config.obs_keys is not None else sorted(all_shapes)
        missing = [k for k in keys if k not in all_shapes]
        if missing:
            raise KeyError(f"DiffusionConfig.obs_keys {missing} are not in the data's shape_meta; known: {sorted(all_shapes)}")
        if not keys:
            raise ValueError("Diffusion Policy needs at least one observation key")
        self.shapes = {k: all_shapes[k] for k in keys}
        self.low_dim_keys = [k for k in keys if not _is_image(k, self.shapes[k])]
        self.image_keys = [k for k in keys if _is_image(k, self.shapes[k])]
        self.image_cores = nn.ModuleDict()
        self.crops = nn.ModuleDict()
        for k in self.image_keys:
            self._add_camera(k, config)
        width = sum(math.prod(self.shapes[k]) for k in self.low_dim_keys)
        width += config.image_feature_dim * len(self.image_keys)
        self.feature_dim = width
        if config.latent_dim is None:
            self.mlp: nn.Module = nn.Identity()
            self.latent_dim = width
        else:
            layers: list[nn.Module] = []
            for h in config.phi_hidden_dims:
                layers += [nn.Linear(width, h), nn.Mish()]
                width = h
            layers.append(nn.Linear(width, config.latent_dim))
            self.mlp = nn.Sequential(*layers)
            self.latent_dim = config.latent_dim

    def _add_camera(self, key: str, config: DiffusionConfig) -> None:
        # robomimic imports torchvision (and its registries): only pay for it with cameras.
        from robomimic.models.obs_core import CropRandomizer, VisualCore

        c, h, w = self.shapes[key]
        if c not in (1, 3, 4):
            raise ValueError(f"image key {key!r}: shape_meta shape {self.shapes[key]} is not (C, H, W)")
        shape = (c, h, w)
        if config.crop_fraction is not None and config.crop_fraction < 1.0:
            # Even crop sides: robomimic's shape arithmetic for stride-2 backbones assumes them.
            ch, cw = (max(2, 2 * (round(n * config.crop_fraction) // 2)) for n in (h, w))
            if ch < h and cw < w:
                self.crops[key] = CropRandomizer(input_shape=shape, crop_height=ch, crop_width=cw)
                shape = (c, ch, cw)
        backbone_kwargs: dict[str, Any] = {"pretrained": False} if "ResNet" in config.image_backbone else {}
        core = VisualCore(
            input_shape=shape,
            backbone_class=config.image_backbone,
            backbone_kwargs=backbone_kwargs,
            pool_class="SpatialSoftmax",
            pool_kwargs={"num_kp": config.spatial_softmax_num_kp, "learnable_temperature": False,
                         "temperature": 1.0, "noise_std": 0.0},
            flatten=True,
            feature_dimension=config.image_feature_dim,
        )
        if config.image_group_norm:
            _batchnorm_to_groupnorm(core)
        self.image_cores[key] = core

    def forward(self, obs: ObsDict) -> Tensor:
        """{key: (B, T, *shape)} (low-dim normalized, images float in [0, 1]) → (B, T, D)."""
        missing = [k for k in self.shapes if k not in obs]
        if missing:
            raise KeyError(f"observation lacks keys {missing} the policy was built with; got {sorted(obs)}")
        first = obs[next(iter(self.shapes))]
        b, t = first.shape[:2]
        feats = [obs[k].reshape(b, t, -1) for k in self.low_dim_keys]
        for k in self.image_keys:
            x = obs[k].reshape(b * t, *obs[k].shape[2:])
            if k in self.crops:
                x = self.crops[k].forward_in(x)
                f = self.crops[k].forward_out(self.image_cores[k](x))
            else:
                f = self.image_cores[k](x)
            feats.append(f.reshape(b, t, -1))
        return self.mlp(torch.cat(feats, dim=-1))
