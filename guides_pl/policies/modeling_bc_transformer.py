"""BC-Transformer (robomimic 0.3.0's `bc_transformer` template) as a :class:`GuidablePolicy`.

The network *is* robomimic's `TransformerGMMActorNetwork` (held as `self.net`), so a robomimic
checkpoint's `nets.policy.*` parameters load onto `net.*` unchanged. We only split its forward
pass at the seam GUIDES needs. Where the split lies is `inject_at`:

* `"transformer_output"` (default; every checkpoint made before the option acts as it did):
  φ (`encode`) = ObservationEncoder per frame → `embed_encoder` + timestep embedding + LayerNorm
  + dropout → GPT backbone, output (B, T, D), D = `embed_dim`; D (`decode`) = robomimic's
  ObservationDecoder (linear heads for GMM means, scales, logits) per frame → tanh on means,
  softplus scales + min_std → `MixtureSameFamily` over (B, T). g is added to what the GMM head
  reads, so D(φ + g) = Dφ + (a state-independent offset per instruction, up to the tanh).
* `"tokens"`: φ = ObservationEncoder + input embedding (`embed_encoder`, timestep embedding,
  LayerNorm, dropout): every frame's token embedding (B, T, D); D = GPT backbone + GMM head. g is
  added to every frame's token before the GPT, so the transformer can mix it with the state. This
  is the seed's split ("freeze the large visual encoder, train the policy head after it").
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, ClassVar

import torch
import torch.distributions as D
import torch.nn.functional as F
from torch import Tensor, nn

from guides_pl.policies.base import GuidablePolicy, ObsDict, add_guidance
from guides_pl.policies.configuration_bc_transformer import BCTransformerConfig
from guides_pl.policies.gpt_fast import gpt_forward, use_sdpa
from guides_pl.policies.module import BasePolicyModule
from guides_pl.policies.normalizer import Normalizer
from guides_pl.policies.obs_encoder import (
    encoder_kwargs,
    register_obs_modalities,
    robomimic_obs_shapes,
    split_modalities,
)

_TOKEN_NETS = ("encoder", "embed_encoder", "embed_timestep", "embed_ln", "embed_drop")
# φ's robomimic sub-networks for each injection point (`net.params` holds the learned timestep
# embedding, part of the input embedding: φ for both).
_PHI_NETS = {"transformer_output": (*_TOKEN_NETS, "transformer"), "tokens": _TOKEN_NETS}


class BCTransformerPolicy(GuidablePolicy):
    """Transformer-GMM policy over a window of `context_length` frames.

    `inject_at` ("transformer_output" | "tokens", see the module docstring) sets the φ/D split.

    Args:
        config: architecture hyper-parameters.
        shape_meta: ``{"obs": {key: shape}, "action_dim": A}`` (images (3, H, W)).
        normalizer: maps raw low-dim obs / actions to the network's space and back.
    """

    injection_points: ClassVar[tuple[str, ...]] = ("transformer_output", "tokens")

    def __init__(self, config: BCTransformerConfig, shape_meta: dict[str, Any], normalizer: Normalizer) -> None:
        super().__init__()
        from robomimic.models.policy_nets import TransformerGMMActorNetwork

        self.config = config
        self.low_dim_keys, self.rgb_keys = split_modalities(shape_meta)
        register_obs_modalities(self.low_dim_keys, self.rgb_keys)
        shapes = robomimic_obs_shapes(shape_meta)
        self.obs_keys = list(shapes)
        self.action_dim = int(shape_meta["action_dim"])
        self.net = TransformerGMMActorNetwork(
            obs_shapes=shapes,
            ac_dim=self.action_dim,
            transformer_embed_dim=config.embed_dim,
            transformer_num_layers=config.num_layers,
            transformer_num_heads=config.num_heads,
            transformer_context_length=config.context_length,
            transformer_emb_dropout=config.emb_dropout,
            transformer_attn_dropout=config.attn_dropout,
            transformer_block_output_dropout=config.block_output_dropout,
            transformer_sinusoidal_embedding=config.sinusoidal_embedding,
            transformer_activation=config.activation,
            transformer_nn_parameter_for_timesteps=config.nn_parameter_for_timesteps,
            num_modes=config.gmm_num_modes,
            min_std=config.gmm_min_std,
            std_activation=config.gmm_std_activation,
            low_noise_eval=config.gmm_low_noise_eval,
            encoder_kwargs=encoder_kwargs(config, [shapes[k] for k in self.rgb_keys]),
        )
        if config.fast_attention:
            use_sdpa(self.net)
        self.normalizer = normalizer
        self.latent_dim = config.embed_dim
        self.obs_horizon = config.context_length

    # ------------------------------------------------------------------ inputs
    def _prepare_obs(self, obs: ObsDict) -> dict[str, Tensor]:
        """Raw obs {key: (B, T, *shape)} → normalized network inputs (B, T_ctx, *shape).

        Images may come as uint8 (B, T, H, W, 3) (straight from an env) or as float (B, T, 3, H, W)
        in [0, 1] (the data module's batches). Windows shorter than the context are padded by
        repeating the first frame, as robomimic pads the start of an episode."""
        missing = [k for k in self.obs_keys if k not in obs]
        if missing:
            raise KeyError(f"observation lacks keys {missing} this policy was trained on (has {sorted(obs)})")
        out = {}
        for k in self.obs_keys:
            x = obs[k]
            if k in self.rgb_keys and x.dtype == torch.uint8:
                x = x.permute(0, 1, 4, 2, 3) if x.shape[-1] in (1, 3) else x
                x = x.float() / 255.0
            out[k] = x.float()
        out = self.normalizer.normalize_obs(out)
        t = next(iter(out.values())).shape[1]
        h = self.obs_horizon
        if t > h:
            out = {k: v[:, -h:] for k, v in out.items()}
        elif t < h:
            out = {k: torch.cat([v[:, :1].expand(-1, h - t, *v.shape[2:]), v], dim=1) for k, v in out.items()}
        return out

    # ------------------------------------------------------------------ φ and D
    def _tokens(self, obs: ObsDict) -> Tensor:
        """Raw obs → every frame's token embedding (B, T_ctx, D), the GPT's input."""
        import robomimic.utils.tensor_utils as TensorUtils

        x = self._prepare_obs(obs)
        feats = TensorUtils.time_distributed({"obs": x}, self.net.nets["encoder"], inputs_as_kwargs=True)
        return self.net.input_embedding(feats)

    def encode(self, obs: ObsDict, last_only: bool = False) -> Tensor:
        """φ: raw obs {key: (B, T, *shape)} → latent (B, T_ctx, D=embed_dim): the transformer output
        (`inject_at="transformer_output"`) or the token embeddings (`"tokens"`).

        `last_only=True` (transformer output only) returns the current (last) frame's latent
        (B, 1, D), skipping the work the other frames' outputs would need in the last block (see
        `gpt_fast`); the tokens are always returned for every frame, the GPT needs them all."""
        tokens = self._tokens(obs)
        if self.inject_at == "tokens":
            return tokens
        return gpt_forward(self.net.nets["transformer"], tokens, last_only=last_only)

    def decode(self, latent: Tensor, low_noise: bool | None = None, last_only: bool = False,
               **kwargs: Any) -> D.Distribution:
        """D: latent (B, T, D) → GMM over normalized actions, batch shape (B, T) (or (B, 1) with
        `last_only` at `inject_at="tokens"`), event (A,).

        At `inject_at="tokens"` the latent is the token sequence and D runs the GPT first.
        `low_noise` (default: robomimic's rule, low-noise in eval mode) shrinks every component
        to std 1e-4 so that sampling picks (approximately) a mode."""
        import robomimic.utils.tensor_utils as TensorUtils

        if self.inject_at == "tokens":
            latent = gpt_forward(self.net.nets["transformer"], latent, last_only=last_only)
        out = TensorUtils.time_distributed(latent, self.net.nets["decoder"])
        means = torch.tanh(out["mean"])
        if low_noise is None:
            low_noise = self.config.gmm_low_noise_eval and not self.training
        if low_noise:
            scales = torch.ones_like(means) * 1e-4
        else:
            act = F.softplus if self.config.gmm_std_activation == "softplus" else torch.exp
            scales = act(out["scale"]) + self.config.gmm_min_std
        comp = D.Independent(D.Normal(loc=means, scale=scales), 1)
        return D.MixtureSameFamily(D.Categorical(logits=out["logits"]), comp)

    # ------------------------------------------------------------------ loss / act
    def compute_loss(self, batch: dict[str, Any], guidance: Tensor | None = None) -> dict[str, Tensor]:
        """NLL of the current step's action (or all steps with `supervise_all_steps`).

        batch: {"obs": {key: (B, T, *shape)}, "actions": (B, T, A)} raw, T ≥ context_length; the
        first `context_length` frames are used, the current step being the last of them."""
        h = self.obs_horizon
        t = batch["actions"].shape[1]
        if t < h:
            raise ValueError(
                f"batch has {t} frames but the BC-Transformer needs context_length={h} (set the data "
                f"module's frame_stack to {h})"
            )
        obs = {k: v[:, :h] for k, v in batch["obs"].items()}
        actions = self.normalizer.normalize_actions(batch["actions"][:, :h].float())
        if self.config.supervise_all_steps:
            dist = self.decode(add_guidance(self.encode(obs), guidance), low_noise=False)
            log_probs = dist.log_prob(actions)
        else:
            # Only the current frame is supervised: φ and D evaluate it alone (same loss value).
            latent = self.encode(obs, last_only=True)
            if guidance is not None and guidance.dim() == 3 and latent.shape[1] == 1:
                guidance = guidance[:, -1:]
            dist = self.decode(add_guidance(latent, guidance), low_noise=False, last_only=True)
            log_probs = dist.log_prob(actions[:, -1:])
        loss = -log_probs.mean()
        return {"loss": loss, "log_likelihood": -loss.detach()}

    @torch.no_grad()
    def act(self, obs_history: ObsDict, guidance: Tensor | None = None) -> Tensor:
        """Raw obs {key: (B, T, *shape)} → raw action (B, 1, A) for the last frame.

        Samples the GMM like robomimic's `get_action` (every frame, keep the last), so with the
        same torch seed it returns the same action as robomimic's RolloutPolicy."""
        dist = self.decode(add_guidance(self.encode(obs_history), guidance))
        action = dist.sample()[:, -1:]
        return self.normalizer.unnormalize_actions(action)

    def encoder_parameters(self) -> Iterator[nn.Parameter]:
        """φ: observation encoder and input embedding, plus the GPT backbone at
        `inject_at="transformer_output"`."""
        for name in _PHI_NETS[self.inject_at]:
            if name in self.net.nets:
                yield from self.net.nets[name].parameters()
        yield from self.net.params.parameters()


class BCTransformerModule(BasePolicyModule):
    """LightningModule for the BC-Transformer (see :class:`BasePolicyModule` for the training
    arguments; `config` is a :class:`BCTransformerConfig` or a dict of its fields)."""

    architecture: ClassVar[str] = "bc_transformer"
    config_class: ClassVar[type] = BCTransformerConfig

    def __init__(
        self,
        config: BCTransformerConfig | None = None,
        *,
        policy: GuidablePolicy | None = None,
        lr: float = 1e-4,
        weight_decay: float = 0.01,
        betas: Sequence[float] = (0.9, 0.999),
        lr_scheduler: str | None = None,
        lr_warmup_steps: int = 0,
        lr_milestones: Sequence[int] = (),
        lr_decay_factor: float = 0.1,
        epoch_every_n_steps: int | None = 100,
        init_from: str | None = None,
    ) -> None:
        super().__init__(
            config,
            policy=policy,
            lr=lr,
            weight_decay=weight_decay,
            betas=betas,
            lr_scheduler=lr_scheduler,
            lr_warmup_steps=lr_warmup_steps,
            lr_milestones=lr_milestones,
            lr_decay_factor=lr_decay_factor,
            epoch_every_n_steps=epoch_every_n_steps,
            init_from=init_from,
        )

    def make_policy(self, shape_meta: dict[str, Any], normalizer: Normalizer) -> BCTransformerPolicy:
        return BCTransformerPolicy(self.config, shape_meta, normalizer)
