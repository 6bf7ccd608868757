"""Diffusion Policy (Chi et al. 2023) as a `GuidablePolicy`: `decode(encode(obs) + g)`.

φ (`DiffusionObsEncoder`, :mod:`guides_pl.policies.diffusion_obs_encoder`) maps each observation
frame to a latent, giving (B, T_o, D); guidance g ((B, D) or (B, T_o, D)) is added there. D is the conditional 1-D UNet denoiser, conditioned on the
flattened (φ(x) + g) of width T_o · D. Training uses diffusers' `DDPMScheduler` (ε-prediction on
actions normalized to [-1, 1]); sampling uses `DDIMScheduler` (10 steps by default) or DDPM.

The φ/D split is the same for both injection points (`inject_at`); what changes is how D reads g:

* `"obs_latent"` (default; every checkpoint made before the option): g only through φ(x) + g,
  i.e. through the global conditioning every FiLM layer reads.
* `"film"`: as above, and g (the current frame's, (B, D)) also enters every residual block's FiLM
  generator through its own zero-initialised Mish → Linear (`ConditionalUnet1D.add_guidance_film`,
  part of D), so D has weights that read g alone, whatever the observation latent is.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from torch import Tensor, nn

from guides_pl.policies.configuration_diffusion import DiffusionConfig
from guides_pl.policies.diffusion_obs_encoder import DiffusionObsEncoder
from guides_pl.policies.guidable import GuidablePolicy, ObsDict, add_guidance
from guides_pl.policies.normalizer import Normalizer
from guides_pl.policies.unet1d import ConditionalUnet1D


class DiffusionPolicy(GuidablePolicy):
    """Diffusion Policy with the GUIDES seam.

    Args:
        config: architecture and sampler (`DiffusionConfig`).
        shape_meta: `{"obs": {key: shape}, "action_dim": A}` from the data module.
        normalizer: the policy's `Normalizer` (buffers, saved with the weights). When None it is
            built from `stats` (the data module's `NormalizationStats` or its `to_dict()`) with
            the config's modes; both None gives identity normalization.

    Shapes: T_o = config.obs_horizon, H = config.horizon, A = action_dim, D = latent_dim.
    """

    injection_points: ClassVar[tuple[str, ...]] = ("obs_latent", "film")

    def __init__(
        self,
        config: DiffusionConfig,
        shape_meta: Mapping[str, Any],
        normalizer: Normalizer | None = None,
        stats: Any = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.shape_meta = {"obs": {k: list(v) for k, v in shape_meta["obs"].items()},
                           "action_dim": int(shape_meta["action_dim"])}
        self.action_dim = self.shape_meta["action_dim"]
        self.obs_horizon = config.obs_horizon
        self.horizon = config.horizon
        self.n_action_steps = config.n_action_steps
        if normalizer is None:
            normalizer = Normalizer.from_stats(
                stats, self.shape_meta, obs_mode=config.obs_normalization, action_mode=config.action_normalization
            )
        self.normalizer = normalizer
        self.phi = DiffusionObsEncoder(config, self.shape_meta)
        self.latent_dim = self.phi.latent_dim
        self.unet = ConditionalUnet1D(
            action_dim=self.action_dim,
            global_cond_dim=self.obs_horizon * self.latent_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
            diffusion_step_embed_dim=config.diffusion_step_embed_dim,
            film_scale=config.film_scale,
        )
        self.noise_scheduler = self.make_scheduler("DDPM")

    def _prepare_injection(self, point: str) -> None:
        if point == "film":
            self.unet.add_guidance_film(self.latent_dim)

    def _film_guidance(self, guidance: Tensor | None) -> Tensor | None:
        """g for the FiLM inputs: the current frame's (B, D), only at `inject_at="film"`."""
        if guidance is None or self.inject_at != "film":
            return None
        return guidance[:, -1] if guidance.dim() == 3 else guidance

    # ----------------------------------------------------------------------------- schedulers
    def make_scheduler(self, kind: str) -> DDPMScheduler | DDIMScheduler:
        """A fresh diffusers scheduler ("DDPM" or "DDIM") with this policy's noise schedule."""
        c = self.config
        common = dict(
            num_train_timesteps=c.num_train_timesteps, beta_start=c.beta_start, beta_end=c.beta_end,
            beta_schedule=c.beta_schedule, clip_sample=c.clip_sample, prediction_type=c.prediction_type,
        )
        if kind == "DDPM":
            return DDPMScheduler(variance_type="fixed_small", **common)
        if kind == "DDIM":
            return DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **common)
        raise ValueError(f"unknown scheduler {kind!r}; use 'DDIM' or 'DDPM'")

    # ----------------------------------------------------------------------------- φ and D
    def _prepare_obs(self, obs: ObsDict) -> ObsDict:
        """Raw obs → network inputs: low-dim normalized; uint8 (…, H, W, C) images to float CHW."""
        device = self.unet.final_conv[1].weight.device
        out: dict[str, Tensor] = {}
        for k in self.phi.shapes:
            if k not in obs:
                raise KeyError(f"observation lacks key {k!r} the policy was built with; got {sorted(obs)}")
            v = obs[k].to(device)
            if k in self.phi.image_keys:
                if v.dtype == torch.uint8:
                    v = v.float() / 255.0
                c = self.phi.shapes[k][0]
                if v.shape[-3] != c and v.shape[-1] == c:
                    v = v.movedim(-1, -3)
            else:
                v = v.float()
            out[k] = v
        return self.normalizer.normalize_obs(out)

    def encode(self, obs: ObsDict) -> Tensor:
        """φ: raw obs {key: (B, T, *shape)} → latent (B, T, D)."""
        return self.phi(self._prepare_obs(obs))

    def decode(self, latent: Tensor, sample: Tensor | None = None, timestep: Tensor | int | None = None,
               guidance: Tensor | None = None, **kwargs: Any) -> Tensor:
        """D: the denoiser ε_θ(a_k, k | φ(x) + g) (and g itself at `inject_at="film"`).

        Args:
            latent: (B, T_o, D), φ(x) + g.
            sample: noisy normalized actions a_k, (B, H, A).
            timestep: k, (B,) or an int.
            guidance: g (B, D) or (B, T_o, D), read by the FiLM inputs at `inject_at="film"` only.

        Returns:
            predicted noise (or clean actions for prediction_type="sample"), (B, H, A).
        """
        if sample is None or timestep is None:
            raise TypeError("DiffusionPolicy.decode needs sample (B, H, A) and timestep; use sample_actions() to sample")
        if latent.dim() != 3 or latent.shape[1:] != (self.obs_horizon, self.latent_dim):
            raise ValueError(
                f"latent must be (B, {self.obs_horizon}, {self.latent_dim}), got {tuple(latent.shape)}"
            )
        return self.unet(sample, timestep, latent.flatten(1), guidance=self._film_guidance(guidance))

    # ----------------------------------------------------------------------------- training
    def compute_loss(self, batch: dict[str, Any], guidance: Tensor | None = None) -> dict[str, Tensor]:
        """Denoising loss on a batch of robomimic windows.

        batch["obs"][key]: (B, T, *shape) with T ≥ H; the first T_o frames are the observation
        (frame T_o - 1 is "now"). batch["actions"]: (B, T, A), the first H are the target.
        guidance: None, (B, D) or (B, T_o, D).

        Returns {"loss": scalar mse}.
        """
        actions = batch["actions"]
        if actions.dim() != 3 or actions.shape[1] < self.horizon:
            raise ValueError(
                f"batch['actions'] must be (B, T >= {self.horizon}, A), got {tuple(actions.shape)}: set the data "
                f"config to frame_stack={self.obs_horizon}, seq_length={self.config.seq_length}"
            )
        obs = {k: v[:, : self.obs_horizon] for k, v in batch["obs"].items() if k in self.phi.shapes}
        latent = add_guidance(self.encode(obs), guidance)
        trajectory = self.normalizer.normalize_actions(actions[:, : self.horizon].to(latent.device).float())
        noise = torch.randn_like(trajectory)
        steps = torch.randint(0, self.config.num_train_timesteps, (trajectory.shape[0],), device=trajectory.device)
        noisy = self.noise_scheduler.add_noise(trajectory, noise, steps)
        pred = self.decode(latent, noisy, steps, guidance=guidance)
        target = noise if self.config.prediction_type == "epsilon" else trajectory
        err = F.mse_loss(pred, target, reduction="none")
        if self.config.mask_padding and "pad_mask" in batch:
            mask = batch["pad_mask"][:, : self.horizon].to(err.device).unsqueeze(-1).float()
            loss = (err * mask).sum() / (mask.sum() * err.shape[-1]).clamp_min(1.0)
        else:
            loss = err.mean()
        return {"loss": loss}

    # ----------------------------------------------------------------------------- sampling
    @torch.no_grad()
    def sample_actions(
        self,
        latent: Tensor,
        generator: torch.Generator | None = None,
        scheduler: str | None = None,
        num_inference_steps: int | None = None,
        noise: Tensor | None = None,
        guidance: Tensor | None = None,
    ) -> Tensor:
        """Reverse diffusion from Gaussian noise: latent (B, T_o, D) → normalized actions (B, H, A).

        Args:
            generator: seeds the initial noise (and DDPM's per-step noise): same seed, same actions.
            scheduler: "DDIM" or "DDPM" (default: config.inference_scheduler).
            num_inference_steps: default config.num_inference_steps (None: num_train_timesteps).
            noise: explicit initial sample (B, H, A) instead of drawing one.
            guidance: g for the FiLM inputs at `inject_at="film"` ((B, D) or (B, T_o, D)).
        """
        sched = self.make_scheduler(scheduler or self.config.inference_scheduler)
        steps = num_inference_steps or self.config.num_inference_steps or self.config.num_train_timesteps
        sched.set_timesteps(steps, device=latent.device)
        cond = latent.flatten(1)
        if noise is None:
            noise = torch.randn((latent.shape[0], self.horizon, self.action_dim), generator=generator,
                                device=latent.device if generator is None else generator.device, dtype=latent.dtype)
        x = noise.to(latent.device, latent.dtype)
        if latent.shape[1:] != (self.obs_horizon, self.latent_dim):
            raise ValueError(f"latent must be (B, {self.obs_horizon}, {self.latent_dim}), got {tuple(latent.shape)}")
        film = self._film_guidance(guidance)
        for t in sched.timesteps:
            model_out = self.unet(x, t, cond, guidance=film)
            x = sched.step(model_out, t, x, generator=generator).prev_sample
        return x

    @torch.no_grad()
    def act(
        self,
        obs_history: ObsDict,
        guidance: Tensor | None = None,
        generator: torch.Generator | None = None,
        num_inference_steps: int | None = None,
        scheduler: str | None = None,
    ) -> Tensor:
        """Raw obs {key: (B, T ≥ T_o, *shape)} (last T_o frames used) → raw actions (B, n_action_steps, A).

        The executed chunk starts at the current frame: predicted indices
        [T_o - 1, T_o - 1 + n_action_steps).
        """
        short = {k: tuple(obs_history[k].shape) for k in self.phi.shapes if k in obs_history
                 and obs_history[k].shape[1] < self.obs_horizon}
        if short:
            raise ValueError(f"act needs {self.obs_horizon} observation frames per key, got shapes {short}")
        obs = {k: v[:, -self.obs_horizon:] for k, v in obs_history.items() if k in self.phi.shapes}
        latent = add_guidance(self.encode(obs), guidance)
        naction = self.sample_actions(latent, generator, scheduler, num_inference_steps, guidance=guidance)
        actions = self.normalizer.unnormalize_actions(naction)
        start = self.obs_horizon - 1
        return actions[:, start : start + self.n_action_steps]

    def encoder_parameters(self) -> Iterator[nn.Parameter]:
        return self.phi.parameters()


def __getattr__(name: str) -> Any:
    # The LightningModule moved to `guides_pl.policies.lightning_modules` (this module builds the
    # policy for inference with torch only); a config's old class_path gets told where it went.
    if name == "DiffusionPolicyModule":
        raise AttributeError(f"{name} moved: use class_path guides_pl.policies.lightning_modules.{name} "
                             f"(or guides_pl.policies.{name})")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
