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
from guides_pl.policies.frame_cache import WindowCache
from guides_pl.policies.gpt_fast import gpt_forward, use_sdpa
from guides_pl.policies.module import ADAMW_DEFAULTS, BasePolicyModule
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
        # Per-frame embeddings of the last window (`frame_cache`); rollouts switch it on
        # (`GuidablePolicyRollout`), None recomputes every frame at every call.
        self.window_cache: WindowCache | None = None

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
    def _frame_embeddings(self, x: dict[str, Tensor]) -> Tensor:
        """Normalized inputs {key: (B, T, *shape)} → per-frame embeddings (B, T, D): the observation
        encoder and `embed_encoder`, frame by frame (before the timestep embedding)."""
        import robomimic.utils.tensor_utils as TensorUtils

        feats = TensorUtils.time_distributed({"obs": x}, self.net.nets["encoder"], inputs_as_kwargs=True)
        return self.net.nets["embed_encoder"](feats)

    def _tokens(self, obs: ObsDict) -> tuple[Tensor, bool | None]:
        """Raw obs → (every frame's token embedding (B, T_ctx, D), the GPT's input; whether the
        window cache holds this very window (None: cache not in use)).

        Same arithmetic as robomimic's `input_embedding`; at rollout time the per-frame embeddings
        of frames seen in the previous window come from `window_cache` (`frame_cache`)."""
        x = self._prepare_obs(obs)
        cache = self.window_cache
        if cache is not None and cache.usable(self, next(iter(x.values())).shape[0], cache.max_batch):
            emb, same = cache.frames(x, self.net.parameters(), self._frame_embeddings)
        else:
            emb, same = self._frame_embeddings(x), None
        net = self.net
        if net.transformer_nn_parameter_for_timesteps:
            emb = emb + net.params["embed_timestep"]
        else:
            emb = emb + net.embed_timesteps(emb)
        return net.nets["embed_drop"](net.nets["embed_ln"](emb)), same

    def encode(self, obs: ObsDict, last_only: bool = False) -> Tensor:
        """φ: raw obs {key: (B, T, *shape)} → latent (B, T_ctx, D=embed_dim): the transformer output
        (`inject_at="transformer_output"`) or the token embeddings (`"tokens"`).

        `last_only=True` (transformer output only) returns the current (last) frame's latent
        (B, 1, D), skipping the work the other frames' outputs would need in the last block (see
        `gpt_fast`); the tokens are always returned for every frame, the GPT needs them all.
        With the window cache in use, φ of a window seen at the previous call (e.g. the gate's φ,
        then `act`'s) is computed once."""
        tokens, same = self._tokens(obs)
        if self.inject_at == "tokens":
            return tokens
        backbone = self.net.nets["transformer"]
        if same is None:
            return gpt_forward(backbone, tokens, last_only=last_only)
        cache = self.window_cache
        if last_only and same and cache.has(("gpt", False)):  # e.g. the gate's φ of this window
            return cache.get(("gpt", False))[:, -1:]
        return cache.memo(("gpt", last_only), same, lambda: gpt_forward(backbone, tokens, last_only=last_only))

    def decode(self, latent: Tensor, low_noise: bool | None = None, last_only: bool = False,
               **kwargs: Any) -> D.Distribution:
        """D: latent (B, T, D) → GMM over normalized actions, batch shape (B, T) (or (B, 1) with
        `last_only` at `inject_at="tokens"`), event (A,).

        At `inject_at="tokens"` the latent is the token sequence and D runs the GPT first.
        `low_noise` (default: robomimic's rule, low-noise in eval mode) shrinks every component
        to std 1e-4 so that sampling picks (approximately) a mode."""
        return _gmm(*self._gmm_params(latent, low_noise, last_only))

    def _gmm_params(self, latent: Tensor, low_noise: bool | None = None,
                    last_only: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """(logits (B, T, K), means (B, T, K, A), stds (B, T, K, A)) of the GMM `decode` returns."""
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
        return out["logits"], means, scales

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
    def act(self, obs_history: ObsDict, guidance: Tensor | None = None, last_only: bool = False) -> Tensor:
        """Raw obs {key: (B, T, *shape)} → raw action (B, 1, A) for the last frame.

        Samples the GMM like robomimic's `get_action` (every frame, keep the last), so with the
        same torch seed it returns the same action as robomimic's RolloutPolicy. `last_only=True`
        (what rollouts ask for, `GuidablePolicyRollout`) computes only the last frame's output
        (last GPT block and head) and draws the random numbers of all T frames (`_sample_last`):
        the same action up to float rounding; the default keeps every checkpoint's actions bit
        for bit."""
        if not last_only:
            dist = self.decode(add_guidance(self.encode(obs_history), guidance))
            return self.normalizer.unnormalize_actions(dist.sample()[:, -1:])
        if self.inject_at == "tokens":
            params = self._gmm_params(add_guidance(self.encode(obs_history), guidance), last_only=True)
        else:
            if guidance is not None and guidance.dim() == 3:
                guidance = guidance[:, -1:]
            params = self._gmm_params(add_guidance(self.encode(obs_history, last_only=True), guidance))
        return self.normalizer.unnormalize_actions(_sample_last(*params, t=self.obs_horizon))

    def encoder_parameters(self) -> Iterator[nn.Parameter]:
        """φ: observation encoder and input embedding, plus the GPT backbone at
        `inject_at="transformer_output"`."""
        for name in _PHI_NETS[self.inject_at]:
            if name in self.net.nets:
                yield from self.net.nets[name].parameters()
        yield from self.net.params.parameters()


def _gmm(logits: Tensor, means: Tensor, scales: Tensor) -> D.MixtureSameFamily:
    """robomimic's GMM: K components over A dims, batch shape logits.shape[:-1]."""
    comp = D.Independent(D.Normal(loc=means, scale=scales), 1)
    return D.MixtureSameFamily(D.Categorical(logits=logits), comp)


def _sample_last(logits: Tensor, means: Tensor, scales: Tensor, t: int) -> Tensor:
    """Sample of the GMM of the last frame (logits (B, 1, K), means and stds (B, 1, K, A)) that
    draws exactly the random numbers robomimic's sample over all `t` frames draws, so that the
    last frame's action is the one robomimic returns: the other frames get placeholder parameters
    (logits 0, mean 0, std 1) and are dropped (torch's CPU samplers draw the random numbers of
    each row and element in order, whatever the parameters; tests check the equality with
    robomimic). Returns (B, 1, A)."""
    def pad(x: Tensor, fill: float) -> Tensor:
        full = x.new_full((x.shape[0], t, *x.shape[2:]), fill)
        full[:, -1:] = x
        return full

    return _gmm(pad(logits, 0.0), pad(means, 0.0), pad(scales, 1.0)).sample()[:, -1:]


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
        lr: float = ADAMW_DEFAULTS["lr"],
        weight_decay: float = ADAMW_DEFAULTS["weight_decay"],
        betas: Sequence[float] = ADAMW_DEFAULTS["betas"],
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
