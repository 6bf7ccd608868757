"""Hyper-parameters of Diffusion Policy (Chi et al. 2023, CNN variant), as one dataclass.

Defaults are the paper's robomimic setting; `DiffusionConfig.cpu()` is the small preset the
tests and `configs/policy/diffusion_cpu.yaml` use. The time layout (T_o, H, n_action_steps):

    frame index     0     1     2 ...  8     9 ... 15
    observation     x_-1  x_0                               (obs_horizon = 2; x_0 is "now")
    predicted       a_-1  a_0   a_1 ... a_7  a_8 ... a_14   (horizon = 16)
    executed              a_0   a_1 ... a_7                 (n_action_steps = 8)

which is robomimic's windowing with `frame_stack = obs_horizon` and
`seq_length = horizon - obs_horizon + 1` (2 and 15: T = 16).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

from guides_pl.policies.config_fields import config_from_dict


@dataclass
class DiffusionConfig:
    """Everything that fixes a Diffusion Policy's architecture and sampler.

    Time: obs_horizon T_o, horizon H (predicted actions), n_action_steps (executed per call).

    Observation encoder φ (per frame; output (B, T_o, D)):
        obs_keys: keys to use (None: every key of the data's shape_meta).
        obs_normalization / action_normalization: `Normalizer` modes; actions go to [-1, 1]
            ("minmax") so the sampler can clip x₀ to that range.
        image_backbone: robomimic backbone class (`ResNet18Conv`, `ShallowConv`, ...).
        image_feature_dim: per-camera feature width after the spatial softmax and linear layer.
        spatial_softmax_num_kp: keypoints of the spatial softmax.
        crop_fraction: random crop (train) / centre crop (eval) size as a fraction of the image
            side; 76/84 in the paper. None disables cropping.
        image_group_norm: replace BatchNorm by GroupNorm in the backbone (the paper's choice: batch
            statistics and EMA do not mix).
        latent_dim: if set, a small MLP (`phi_hidden_dims`, Mish) maps the concatenated features
            to D = latent_dim; if None, D is the concatenated width (paper: identity for low-dim).

    Denoiser D (`ConditionalUnet1D`): down_dims, kernel_size, n_groups, diffusion_step_embed_dim,
    film_scale. Its conditioning is the flattened (φ(x) + g), of width T_o · D (and, at the
    guidance's `inject_at="film"`, g itself through zero-initialised FiLM inputs of its own).

    Noise schedule (diffusers): num_train_timesteps, beta_schedule, beta_start/end, clip_sample
    (clip x₀ to [-1, 1] while sampling), prediction_type ("epsilon" or "sample").
    Inference: inference_scheduler ("DDIM" or "DDPM"), num_inference_steps (None: as trained).
    mask_padding: leave padded frames (pad_mask False) out of the loss.
    """

    obs_horizon: int = 2
    horizon: int = 16
    n_action_steps: int = 8

    obs_keys: list[str] | None = None
    obs_normalization: Literal["minmax", "gaussian", "identity"] = "minmax"
    action_normalization: Literal["minmax", "gaussian", "identity"] = "minmax"
    image_backbone: str = "ResNet18Conv"
    image_feature_dim: int = 64
    spatial_softmax_num_kp: int = 32
    crop_fraction: float | None = 76 / 84
    image_group_norm: bool = True
    latent_dim: int | None = None
    phi_hidden_dims: list[int] = field(default_factory=list)

    down_dims: list[int] = field(default_factory=lambda: [256, 512, 1024])
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 256
    film_scale: bool = True

    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 1e-4
    beta_end: float = 2e-2
    clip_sample: bool = True
    prediction_type: Literal["epsilon", "sample"] = "epsilon"
    inference_scheduler: Literal["DDIM", "DDPM"] = "DDIM"
    num_inference_steps: int | None = 10
    mask_padding: bool = False

    def __post_init__(self) -> None:
        self.down_dims = [int(d) for d in self.down_dims]
        self.phi_hidden_dims = [int(d) for d in self.phi_hidden_dims]
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the field when the combination cannot work."""
        if self.obs_horizon < 1:
            raise ValueError(f"DiffusionConfig.obs_horizon must be >= 1, got {self.obs_horizon}")
        if self.n_action_steps < 1:
            raise ValueError(f"DiffusionConfig.n_action_steps must be >= 1, got {self.n_action_steps}")
        if self.obs_horizon - 1 + self.n_action_steps > self.horizon:
            raise ValueError(
                f"DiffusionConfig: obs_horizon - 1 + n_action_steps = {self.obs_horizon - 1 + self.n_action_steps}"
                f" exceeds horizon = {self.horizon}; executed actions must lie inside the prediction"
            )
        multiple = 2 ** (len(self.down_dims) - 1)
        if not self.down_dims or self.horizon % multiple:
            raise ValueError(
                f"DiffusionConfig.horizon = {self.horizon} must be divisible by 2 ** (len(down_dims) - 1) = "
                f"{multiple} (down_dims = {self.down_dims})"
            )
        if self.inference_scheduler not in ("DDIM", "DDPM"):
            raise ValueError(f"DiffusionConfig.inference_scheduler must be 'DDIM' or 'DDPM', got {self.inference_scheduler!r}")
        if self.prediction_type not in ("epsilon", "sample"):
            raise ValueError(f"DiffusionConfig.prediction_type must be 'epsilon' or 'sample', got {self.prediction_type!r}")
        steps = self.num_inference_steps
        if steps is not None and not 1 <= steps <= self.num_train_timesteps:
            raise ValueError(
                f"DiffusionConfig.num_inference_steps = {steps} must lie in [1, num_train_timesteps = "
                f"{self.num_train_timesteps}]"
            )
        if self.crop_fraction is not None and not 0.0 < self.crop_fraction <= 1.0:
            raise ValueError(f"DiffusionConfig.crop_fraction must lie in (0, 1], got {self.crop_fraction}")

    @property
    def seq_length(self) -> int:
        """robomimic `train.seq_length` that yields T = horizon frames with frame_stack = obs_horizon."""
        return self.horizon - self.obs_horizon + 1

    @classmethod
    def cpu(cls, **overrides: Any) -> DiffusionConfig:
        """Small preset for 2 CPU cores: UNet 32/64/128, ~1.1 M parameters on low-dim Lift."""
        base = dict(
            down_dims=[32, 64, 128],
            diffusion_step_embed_dim=32,
            image_backbone="ShallowConv",
            image_feature_dim=32,
            spatial_softmax_num_kp=16,
        )
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (checkpoint metadata, `from_dict` inverse)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DiffusionConfig:
        return config_from_dict(cls, d)

    def replace(self, **changes: Any) -> DiffusionConfig:
        return replace(self, **changes)
