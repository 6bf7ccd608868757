"""`GuidanceFinetune`: Guidance Awareness Training (paper, Methods) as a LightningModule.

From a base checkpoint (ours, robomimic's `model_epoch_*.pth` or `zoo:NAME`) it freezes φ and
trains the decoder D together with ψ_η on the policy's own loss, `policy.compute_loss(batch,
guidance=g)` with g = ψ_η(task, instruction) — `decode(phi(x) + g)`. Where φ ends is the policy's
`inject_at` (`policies/`: the BC-Transformer's "transformer_output" or "tokens", the Diffusion
Policy's "obs_latent" or "film"). The arms without guidance (`guidance="none"`, g = None):

* `control_frozen`: `trainable="decoder"`, the fine-tune's optimizer: exactly the GUIDES arm's
  trainable parameters, optimizer, data and schedule, minus ψ_η (attributes a gain to g).
* `control` (the seed's): `trainable="all"`, `optimizer="base"`: every parameter trains, dropout
  on, with the base run's AdamW settings and LR schedule continued (:mod:`guides_pl.guidance.optim`)
  — the base "continues training" for the GUIDES arm's E_η epochs.

The schedule is E_η = |η|/|θ| · E (:mod:`guides_pl.guidance.schedule`), E read from the base
checkpoint's `epochs_trained`. It is computed once, logged, stored in every checkpoint, and
restored on resume; :class:`FollowGuidanceSchedule` makes the Trainer's `max_epochs` follow it.
The control arm counts the |η| of the AEM it would have had, so both arms train equally long.

Checkpoint metadata (``checkpoint["guides_pl"]``): :mod:`guides_pl.guidance.finetune_checkpoint`;
:func:`guides_pl.guidance.loading.load_guidance_module` rebuilds the module from it alone.
"""

from __future__ import annotations

import contextvars
import logging
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Literal

import lightning.pytorch as pl
import torch
from torch import Tensor, nn

from guides_pl.guidance.aem import AuxiliaryEncodingModule, count_aem_parameters
from guides_pl.guidance.finetune_checkpoint import check_kind, finetune_metadata
from guides_pl.guidance.optim import finetune_optimizer
from guides_pl.guidance.schedule import GuidanceSchedule, compute_schedule
from guides_pl.guidance.text_encoder import DEFAULT_TEXT_ENCODER, TextEncoder, get_text_encoder
from guides_pl.policies.base_checkpoint import BaseCheckpoint, read_base_checkpoint
from guides_pl.policies.epochs import define_epoch, epoch_definition, epochs_trained
from guides_pl.policies.module import ADAMW_DEFAULTS, METADATA_KEY, RNG_KEY
from guides_pl.policies.rng import capture_training_rng, restore_training_rng

log = logging.getLogger(__name__)

AEM_DEFAULTS: dict[str, Any] = {"d_aem": 64, "n_heads": 4, "ffn_hidden": None, "use_task": True, "task_tokens": True,
                                "dropout": 0.0}


class GuidanceFinetune(pl.LightningModule):
    """Fine-tune D and ψ_η of a base policy with φ frozen.

    Args:
        base_ckpt: the base policy: our .ckpt, robomimic `model_epoch_*.pth`, or `zoo:NAME`.
        guidance: "aem" (GUIDES) or "none" (the control arm: no ψ, same everything else).
        inject_at: the policy's injection point (None: its default, as every older checkpoint).
        trainable: "decoder" (φ frozen and in eval mode; D, and ψ_η, train) or "all" (every policy
            parameter trains, dropout on everywhere: the seed's control arm).
        optimizer: "finetune" (`lr`, `weight_decay`, `betas` below, constant rate) or "base"
            (the base run's optimizer settings and LR schedule, continued; ψ_η, if any, joins
            D's group).
        instruction_source: "labels" (the dataset's stored labels), "instructor" (the trained
            Instructor relabels every training frame at `setup` through the rollout's gate,
            cached in the HDF5; :mod:`guides_pl.guidance.instructor_labels`) or "mixed" (each
            window draws the label or the Instructor's answer, `mixed_p` the Instructor's share).
        instruction_field: which label the AEM reads: "next_action" (the paper's I_str^t) or "condition".
        instructor: options of the Instructor and its gate when `instruction_source` is "instructor"
            or "mixed": {"checkpoint": path, "camera": "agentview", "tau_sim": 0.95, "gate": "auto",
            "clip_model": None, "gate_camera", "gate_reference", "n_action_steps"}, as at rollout.
        text_encoder: frozen text encoder name (see :class:`~guides_pl.guidance.text_encoder.TextEncoder`).
        aem: AEM options (`d_aem`, `n_heads`, `ffn_hidden`, `use_task`, `task_tokens`, `dropout`).
        lr, aem_lr, weight_decay, aem_weight_decay, betas: AdamW; ψ uses `aem_lr` (default `lr`)
            and `aem_weight_decay` (default `weight_decay`).
        base_epochs: E; default the base checkpoint's `epochs_trained`.
        schedule_override: fixed E_η (e.g. the seed's 100), bypassing the PAC rule.
        schedule_fraction: E_η = fraction · E instead of the PAC rule (e.g. 0.1).
        min_epochs, max_epochs: clamps on the computed E_η.
        eta_budget: warn when |η|/|θ| exceeds this (the paper's ~1%); None to silence.
        epoch_every_n_steps: gradient steps per epoch; "base" (default) uses the base checkpoint's
            epoch definition, so E and E_η count the same unit.
        ema: EMA of the weights (Diffusion Policy); None = as the base module was trained.
        follow_schedule: attach :class:`FollowGuidanceSchedule`, so the Trainer trains E_η
            epochs whatever its `max_epochs` says (False: the Trainer's `max_epochs` rules).
    """

    def __init__(
        self,
        base_ckpt: str,
        guidance: Literal["aem", "none"] = "aem",
        inject_at: str | None = None,
        trainable: Literal["decoder", "all"] = "decoder",
        optimizer: Literal["finetune", "base"] = "finetune",
        instruction_source: Literal["labels", "instructor", "mixed"] = "labels",
        mixed_p: float = 0.5,
        instruction_field: str = "next_action",
        instructor: dict[str, Any] | None = None,
        text_encoder: str = DEFAULT_TEXT_ENCODER,
        aem: dict[str, Any] | None = None,
        lr: float = ADAMW_DEFAULTS["lr"],
        aem_lr: float | None = None,
        weight_decay: float = ADAMW_DEFAULTS["weight_decay"],
        aem_weight_decay: float | None = None,
        betas: Sequence[float] = ADAMW_DEFAULTS["betas"],
        base_epochs: int | None = None,
        schedule_override: int | None = None,
        schedule_fraction: float | None = None,
        min_epochs: int = 1,
        max_epochs: int | None = None,
        eta_budget: float | None = 0.01,
        epoch_every_n_steps: int | str | None = "base",
        ema: bool | None = None,
        follow_schedule: bool = True,
        _base: BaseCheckpoint | None = None,
    ) -> None:
        super().__init__()
        if guidance not in ("aem", "none"):
            raise ValueError(f"guidance must be 'aem' or 'none', got {guidance!r}")
        if instruction_source not in ("labels", "instructor", "mixed"):
            raise ValueError(f"instruction_source must be 'labels', 'instructor' or 'mixed', got {instruction_source!r}")
        if trainable not in ("decoder", "all"):
            raise ValueError(f"trainable must be 'decoder' or 'all', got {trainable!r}")
        if optimizer not in ("finetune", "base"):
            raise ValueError(f"optimizer must be 'finetune' or 'base', got {optimizer!r}")
        if not 0.0 <= mixed_p <= 1.0:
            raise ValueError(f"mixed_p must lie in [0, 1], got {mixed_p}")
        if instruction_field not in ("next_action", "condition"):
            raise ValueError(f"instruction_field must be 'next_action' or 'condition', got {instruction_field!r}")
        unknown = sorted(set(aem or {}) - set(AEM_DEFAULTS))
        if unknown:
            raise ValueError(f"unknown aem options {unknown}; known: {sorted(AEM_DEFAULTS)}")
        self.save_hyperparameters(ignore=["_base"])
        self.aem_config = {**AEM_DEFAULTS, **(aem or {})}
        self._encoder: TextEncoder | None = None
        # In a fresh context: LightningCLI hands its hyper-parameters to every LightningModule built
        # while it instantiates this one (a ContextVar), and the base module must keep its own.
        self.base = _base if _base is not None else contextvars.Context().run(read_base_checkpoint, base_ckpt)
        self.policy = self.base.module.policy
        # Before φ is frozen: the point decides which parameters are φ (and may add D's own).
        self.policy.set_inject_at(inject_at)
        self.text_dim = self._text_dim()
        self.aem: AuxiliaryEncodingModule | None = None
        if guidance == "aem":
            self.aem = AuxiliaryEncodingModule(self.text_dim, self.policy.latent_dim, **self.aem_config)
        self._phi_eval: list[nn.Module] = []
        if trainable == "decoder":
            self._freeze_phi()
        # Base checkpoints load in eval mode and Lightning keeps a module's mode: D and ψ train,
        # φ stays in eval when frozen (see train()).
        self.train()
        self.eta_params = self.aem.num_parameters() if self.aem is not None else count_aem_parameters(
            self.text_dim, self.policy.latent_dim, self.aem_config["d_aem"], self.aem_config["ffn_hidden"],
            self.aem_config["use_task"],
        )
        self.theta_params = self.policy.num_parameters()
        self.schedule: GuidanceSchedule = compute_schedule(
            self.eta_params, self.theta_params, base_epochs if base_epochs is not None else self.base.epochs_trained,
            override=schedule_override, fraction=schedule_fraction, min_epochs=min_epochs, max_epochs=max_epochs,
        )
        if eta_budget is not None and self.schedule.ratio > eta_budget:
            log.warning("|eta|/|theta| = %.2f%% exceeds the %.2f%% budget (|eta|=%d, |theta|=%d); lower aem.d_aem",
                        100 * self.schedule.ratio, 100 * eta_budget, self.eta_params, self.theta_params)
        log.info("GuidanceFinetune(%s): %s", guidance, self.schedule.describe())
        self.relabel_stats: dict[str, float] | None = None  # set by setup() for the Instructor's labels
        self._resumed_schedule = False
        self._pending_rng: dict[str, Any] | None = None

    # ------------------------------------------------------------------ construction helpers
    def _text_dim(self) -> int:
        if self.hparams["guidance"] == "none":
            return 384 if self.hparams["text_encoder"] == DEFAULT_TEXT_ENCODER else self.text_encoder.dim
        return self.text_encoder.dim

    @property
    def text_encoder(self) -> TextEncoder:
        """The frozen, cached text encoder (shared per process, never part of the state dict)."""
        if self._encoder is None:
            self._encoder = get_text_encoder(self.hparams["text_encoder"])
        return self._encoder

    def phi_parameters(self) -> Iterator[nn.Parameter]:
        """φ's parameters (frozen)."""
        return self.policy.encoder_parameters()

    def _freeze_phi(self) -> None:
        for p in self.policy.encoder_parameters():
            p.requires_grad_(False)
        self._phi_eval = self.policy.encoder_modules()
        for m in self._phi_eval:
            m.eval()

    def train(self, mode: bool = True) -> GuidanceFinetune:
        super().train(mode)
        for m in getattr(self, "_phi_eval", []):
            m.eval()
        return self

    def trainable_parameters(self) -> Iterator[nn.Parameter]:
        """D and ψ_η: everything with requires_grad."""
        return (p for p in self.parameters() if p.requires_grad)

    # ------------------------------------------------------------------ guidance
    def guidance_for(self, tasks: Sequence[str], instructions: Sequence[str]) -> Tensor | None:
        """g (B, D) for a batch of (task description, instruction) pairs; None for the control arm."""
        if self.aem is None:
            return None
        return self.aem.embed_texts(self.text_encoder, tasks, instructions)

    def _batch_guidance(self, batch: Mapping[str, Any]) -> Tensor | None:
        if self.aem is None:
            return None
        field = self.hparams["instruction_field"]
        if field not in batch:
            raise KeyError(
                f"GuidanceFinetune reads batch[{field!r}] but the batch has {sorted(batch)}: the dataset has no "
                "per-step labels (run `guides-pl label` on it, or set instruction_source: instructor)"
            )
        return self.guidance_for(batch["task"], batch[field])

    def forward(self, obs: dict[str, Tensor], tasks: Sequence[str], instructions: Sequence[str]) -> Tensor:
        """Raw obs {key: (B, T_o, *shape)} → raw actions (B, n_action_steps, A), guided."""
        return self.policy.act(obs, guidance=self.guidance_for(tasks, instructions))

    # ------------------------------------------------------------------ Lightning hooks
    def setup(self, stage: str) -> None:
        dm = self.trainer.datamodule if self._trainer is not None else None
        if dm is not None and self.aem is not None and stage in ("fit", "validate"):
            if self.hparams["instruction_source"] in ("instructor", "mixed"):
                from guides_pl.guidance.instructor_labels import relabel_with_instructor

                self.relabel_stats = relabel_with_instructor(
                    dm, self.hparams["instructor"] or {}, field=self.hparams["instruction_field"], policy=self.policy,
                    mode=self.hparams["instruction_source"], mixed_p=self.hparams["mixed_p"])
            self._precompute_embeddings(dm)
        if stage == "fit":
            define_epoch(self.trainer, self.steps_per_epoch())

    def _precompute_embeddings(self, dm: Any) -> None:
        texts: list[str] = list(getattr(dm, "task_descriptions", []) or [])
        store = getattr(getattr(dm, "train_dataset", None), "store", None)
        labels = getattr(store, self.hparams["instruction_field"], None) if store is not None else None
        labels = [] if labels is None else [str(s) for s in set(labels.tolist())]
        n = self.text_encoder.precompute(labels, tokens=False)
        self.text_encoder.precompute(texts, tokens=self.aem_config["task_tokens"])
        log.info("text encoder: %d new label embeddings precomputed (%d cached)", n, len(self.text_encoder))

    def steps_per_epoch(self) -> int | None:
        n = self.hparams["epoch_every_n_steps"]
        if n == "base":
            d = self.base.epoch_definition
            return int(d["steps"]) if d.get("kind") == "gradient_steps" else None
        return None if n is None else int(n)

    def epoch_definition(self) -> dict[str, Any]:
        return epoch_definition(self.steps_per_epoch())

    def on_fit_start(self) -> None:
        s = self.schedule
        metrics = {"guidance/eta_params": float(s.eta_params), "guidance/theta_params": float(s.theta_params),
                   "guidance/eta_ratio": s.ratio, "guidance/E_eta": float(s.epochs),
                   "guidance/E_base": float(s.base_epochs or 0)}
        for lg in self.loggers:
            lg.log_metrics(metrics, step=int(self.global_step))
            lg.log_hyperparams({"schedule": s.to_dict()})
        if self.trainer.max_epochs not in (None, -1, s.epochs) and not self._follows_schedule():
            log.warning("Trainer max_epochs=%s differs from the guidance schedule E_eta=%d (add the "
                        "FollowGuidanceSchedule callback to follow it)", self.trainer.max_epochs, s.epochs)

    def _follows_schedule(self) -> bool:
        return any(isinstance(cb, FollowGuidanceSchedule) for cb in self.trainer.callbacks)

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        g = self._batch_guidance(batch)
        out = self.policy.compute_loss(batch, guidance=g)
        bs = int(batch["actions"].shape[0])
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=bs)
        if g is not None:
            self.log("guidance/g_norm", g.detach().norm(dim=-1).mean(), batch_size=bs)
            if batch_idx == 0:  # |g|/|φ(x)| is measured on it when the epoch ends
                self._ratio_batch = {"obs": batch["obs"], "task": batch["task"],
                                     "instructions": batch[self.hparams["instruction_field"]]}
        return out["loss"]

    @torch.no_grad()
    def g_phi_ratio(self, obs: Mapping[str, Tensor], tasks: Sequence[str], instructions: Sequence[str]) -> Tensor:
        """mean |g| / mean |φ(x)| at the current frame of a batch of windows (a scalar)."""
        h = self.policy.obs_horizon
        latent = self.policy.encode({k: v[:, :h] for k, v in obs.items()})[:, -1]
        g = self.guidance_for(tasks, instructions)
        return g.norm(dim=-1).mean() / latent.norm(dim=-1).mean().clamp_min(1e-12)

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        out = self.policy.compute_loss(batch, guidance=self._batch_guidance(batch))
        self.log("val/loss", out["loss"], prog_bar=True, sync_dist=True, batch_size=int(batch["actions"].shape[0]))
        return out["loss"]

    def on_train_epoch_end(self) -> None:
        if self.aem is not None:
            self.log("guidance/text_cache_hit_rate", self.text_encoder.stats.hit_rate)
            b = getattr(self, "_ratio_batch", None)
            if b is not None:  # ψ's output against φ's at the end of the epoch, on its first batch
                self.log("guidance/g_phi_ratio", self.g_phi_ratio(b["obs"], b["task"], b["instructions"]))
                self._ratio_batch = None

    def configure_optimizers(self) -> Any:
        return finetune_optimizer(self)

    def configure_callbacks(self) -> list[pl.Callback]:
        callbacks: list[pl.Callback] = [FollowGuidanceSchedule()] if self.hparams["follow_schedule"] else []
        use_ema = self.hparams["ema"]
        if use_ema is None:
            use_ema = bool(self.base.hparams.get("ema", False))
        if use_ema:
            from guides_pl.policies.ema import DiffusionEMA

            hp = self.base.hparams
            callbacks.append(DiffusionEMA(power=hp.get("ema_power", 0.75), max_decay=hp.get("ema_max_decay", 0.9999)))
        return callbacks

    # ------------------------------------------------------------------ checkpoints
    def epochs_trained(self) -> int:
        return epochs_trained(self._trainer, self.steps_per_epoch())

    def metadata(self) -> dict[str, Any]:
        """The ``checkpoint["guides_pl"]`` dict (JSON-able)."""
        return finetune_metadata(self)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[METADATA_KEY] = self.metadata()
        checkpoint[RNG_KEY] = capture_training_rng(self._trainer)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        meta = checkpoint.get(METADATA_KEY) or {}
        check_kind(meta)
        if "schedule" in meta:
            # Resume continues the stored schedule, whatever the base checkpoint or clamps say now.
            self.schedule = GuidanceSchedule.from_dict(meta["schedule"])
            self._resumed_schedule = True
        # Restored when the next training epoch starts (dropout, diffusion noise and timesteps
        # draw from it; sanity-check validation in between would consume random numbers).
        self._pending_rng = checkpoint.get(RNG_KEY)

    def on_train_epoch_start(self) -> None:
        if self._pending_rng is not None:
            restore_training_rng(self._trainer, self._pending_rng)
            self._pending_rng = None

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        # A resume from a mid-epoch checkpoint starts no epoch (Lightning skips
        # on_train_epoch_start): the RNG is restored before its first step instead.
        if self._pending_rng is not None:
            restore_training_rng(self._trainer, self._pending_rng)
            self._pending_rng = None


class FollowGuidanceSchedule(pl.Callback):
    """Set the Trainer's `max_epochs` to the module's E_η when fitting starts (also on resume,
    where E_η comes from the checkpoint)."""

    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        schedule = getattr(pl_module, "schedule", None)
        if not isinstance(schedule, GuidanceSchedule):
            raise TypeError(f"FollowGuidanceSchedule needs a module with a GuidanceSchedule, got {type(pl_module).__name__}")
        if trainer.fit_loop.max_epochs != schedule.epochs:
            log.info("max_epochs %s -> E_eta = %d", trainer.fit_loop.max_epochs, schedule.epochs)
        trainer.fit_loop.max_epochs = schedule.epochs
