"""Hyper-parameters of the BC-Transformer (robomimic 0.3.0's `bc_transformer` template).

Field names follow robomimic's config tree (`algo.transformer.*`, `algo.gmm.*`,
`observation.encoder.rgb.*`) so a robomimic checkpoint's config maps onto this one field by
field (:func:`guides_pl.policies.robomimic_import.config_from_robomimic`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class BCTransformerConfig:
    """BC-Transformer-GMM (robomimic's `TransformerGMMActorNetwork`).

    The defaults are the full template: context 10, embed 512, 6 layers, 8 heads, dropout 0.1,
    GMM with 5 modes. The φ/D split is not a hyper-parameter of the network but of the guidance
    (`BCTransformerPolicy.set_inject_at`): by default φ is the observation encoder + GPT backbone
    (output (B, T, embed_dim)) and D the GMM head (robomimic's `ObservationDecoder` + mixture);
    at "tokens" φ ends at the token embeddings and D is GPT + head.

    Attributes:
        context_length: frames the transformer sees (robomimic's `train.frame_stack`).
        supervise_all_steps: NLL on every frame's action instead of only the current one.
        gmm_*: `algo.gmm` (num_modes, min_std, std_activation, low_noise_eval).
        rgb_*: robomimic's VisualCore (conv backbone + spatial-softmax pooling + linear to
            `rgb_feature_dimension`) and CropRandomizer; `rgb_crop_shape=None` crops ~90% of the
            image (the template's 76 of 84).
        obs_normalization / action_normalization: Normalizer modes (robomimic 0.3 trains on raw
            obs and actions, i.e. "identity"; we z-score low-dim obs by default).
        fast_attention: fused attention kernel and a last-frame-only training forward
            (`guides_pl.policies.gpt_fast`); same parameters and outputs, less compute.
    """

    context_length: int = 10
    embed_dim: int = 512
    num_layers: int = 6
    num_heads: int = 8
    emb_dropout: float = 0.1
    attn_dropout: float = 0.1
    block_output_dropout: float = 0.1
    sinusoidal_embedding: bool = False
    activation: str = "gelu"
    nn_parameter_for_timesteps: bool = True
    supervise_all_steps: bool = False

    gmm_num_modes: int = 5
    gmm_min_std: float = 1e-4
    gmm_std_activation: str = "softplus"
    gmm_low_noise_eval: bool = True

    rgb_feature_dimension: int = 64
    rgb_backbone: str = "ResNet18Conv"
    rgb_backbone_kwargs: dict[str, Any] = field(
        default_factory=lambda: {"pretrained": False, "input_coord_conv": False}
    )
    rgb_pool: str = "SpatialSoftmax"
    rgb_pool_kwargs: dict[str, Any] = field(
        default_factory=lambda: {"num_kp": 32, "learnable_temperature": False, "temperature": 1.0, "noise_std": 0.0}
    )
    rgb_crop_randomizer: bool = True
    rgb_crop_shape: list[int] | None = None
    rgb_num_crops: int = 1

    obs_normalization: str = "gaussian"
    action_normalization: str = "identity"
    fast_attention: bool = True

    def __post_init__(self) -> None:
        if self.embed_dim % self.num_heads != 0:
            raise ValueError(f"embed_dim ({self.embed_dim}) must be divisible by num_heads ({self.num_heads})")
        if self.context_length < 1:
            raise ValueError(f"context_length must be >= 1, got {self.context_length}")
        if self.gmm_std_activation not in ("softplus", "exp"):
            raise ValueError(f"gmm_std_activation must be 'softplus' or 'exp', got {self.gmm_std_activation!r}")


def cpu_small() -> BCTransformerConfig:
    """The `bc_transformer_cpu.yaml` preset: embed 64, 2 layers, 4 heads, context 10."""
    return BCTransformerConfig(embed_dim=64, num_layers=2, num_heads=4, rgb_feature_dimension=32)
