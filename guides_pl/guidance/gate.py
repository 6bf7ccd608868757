"""The consecutive-frame similarity gate (paper, "Reducing Inference Cost").

s_t = cos(f(x_t), f(x_{t-1})); the Instructor is queried only when s_t ≤ τ_sim (0.95), otherwise
the previous instruction is reused. f is a CLIP image encoder when one is configured and loadable
(`transformers.CLIPModel` by name or local path), else the frozen φ features of the policy itself
(`policy.encode`, which costs nothing extra at rollout time: φ runs anyway). The gate counts its
queries, so every rollout reports its query rate.

A gate that never reopens (τ_sim = -1, or consecutive frames that never differ enough with the
`previous` reference) asks once per episode; `guides-pl evaluate` refuses the first before rollout
and stops on the second after one episode, unless `--allow-sparse-queries`
(`guides_pl.evaluation.evaluate_checks`, docs/architecture.md "Rollout policies").
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

log = logging.getLogger(__name__)

DEFAULT_TAU_SIM = 0.95
# CLIP's preprocessing constants (openai/clip-vit-*), used when a model folder has no processor config.
_CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
_CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

FrameFeatures = Callable[[Any], Tensor]


class ClipImageFeatures:
    """f(x) = CLIP image embedding of an RGB frame.

    Args:
        model: a `transformers` CLIP model name or local folder (CLIPModel or
            CLIPVisionModelWithProjection weights).
        device: where CLIP runs.
    """

    def __init__(self, model: str, device: str = "cpu") -> None:
        from transformers import CLIPModel, CLIPVisionModelWithProjection

        self.name, self.device = model, device
        try:
            self.model = CLIPModel.from_pretrained(model).to(device).eval()
            self._full = True
        except Exception:  # noqa: BLE001 - a vision-only checkpoint
            self.model = CLIPVisionModelWithProjection.from_pretrained(model).to(device).eval()
            self._full = False
        for p in self.model.parameters():
            p.requires_grad_(False)
        vis = self.model.config.vision_config if self._full else self.model.config
        self.image_size = int(vis.image_size)
        self._mean = torch.tensor(_CLIP_MEAN, device=device).view(1, 3, 1, 1)
        self._std = torch.tensor(_CLIP_STD, device=device).view(1, 3, 1, 1)

    def preprocess(self, frames: Any) -> Tensor:
        """(H, W, 3) or (B, H, W, 3) uint8, or (B, 3, H, W) float in [0, 1] → CLIP pixel values."""
        x = torch.as_tensor(np.asarray(frames) if not isinstance(frames, Tensor) else frames)
        if x.dim() == 3:
            x = x.unsqueeze(0)
        if x.shape[-1] == 3 and x.shape[1] != 3:
            x = x.permute(0, 3, 1, 2)
        x = x.float().to(self.device)
        if x.max() > 1.5:
            x = x / 255.0
        x = torch.nn.functional.interpolate(x, size=(self.image_size, self.image_size), mode="bicubic", align_corners=False)
        return (x.clamp(0, 1) - self._mean) / self._std

    @torch.no_grad()
    def __call__(self, frames: Any) -> Tensor:
        """(B, F) image embeddings."""
        pixels = self.preprocess(frames)
        if self._full:
            out = self.model.get_image_features(pixel_values=pixels)
            # transformers < 5 returns the tensor, >= 5 an output whose pooler_output is projected.
            return out if isinstance(out, Tensor) else out.pooler_output
        return self.model(pixel_values=pixels).image_embeds


class PhiFeatures:
    """f(x) = φ(x) at the current frame: the frozen policy encoder's latent (B, D).

    Args:
        policy: a `GuidablePolicy`; its `encode` gets the observation history {key: (B, T_o, ...)}.
    """

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    @torch.no_grad()
    def __call__(self, obs_history: dict[str, Tensor]) -> Tensor:
        latent = self.policy.encode(obs_history)  # (B, T_o, D)
        return latent[:, -1].float()


@dataclass
class SimilarityGate:
    """Decides, frame by frame, whether to query the Instructor.

    Call :meth:`step` once per control step with that step's features (from :attr:`featurizer` or
    computed by the caller). The first step after :meth:`reset` always queries.

    Attributes:
        tau_sim: query when cos(f_t, f_ref) ≤ tau_sim. 1.0 queries every step; -1.0 only once.
        backend: "clip" or "phi" (what f is), for logs.
        reference: "previous" compares with the previous frame (the paper's s_t = sim(x_t, x_{t-1}));
            "last_query" compares with the frame the current instruction was made for, so a slow
            drift (a 20 Hz arm moving smoothly: consecutive frames are always ~identical) also
            triggers a query once the scene has changed enough.
    """

    tau_sim: float = DEFAULT_TAU_SIM
    featurizer: FrameFeatures | None = None
    backend: str = "phi"
    reference: str = "previous"
    n_steps: int = 0
    n_queries: int = 0
    last_similarity: float | None = None
    similarities: list[float] = field(default_factory=list)
    _prev: Tensor | None = None

    def reset(self) -> None:
        """Start a new episode (counts accumulate across episodes; see :meth:`reset_counts`)."""
        self._prev = None
        self.last_similarity = None

    def reset_counts(self) -> None:
        self.n_steps = self.n_queries = 0
        self.similarities = []

    def features(self, x: Any) -> Tensor:
        if self.featurizer is None:
            raise ValueError("this gate has no featurizer: pass features to step()")
        return self.featurizer(x)

    def step(self, features: Tensor) -> bool:
        """Record one step; True when the Instructor should be queried.

        Args:
            features: (F,) or (1, F) features of the current frame.
        """
        f = features.detach().reshape(-1).float().cpu()
        self.n_steps += 1
        if self._prev is None:
            query = True
            self.last_similarity = None
        else:
            # Clamped: rounding can put identical frames at 1.0000001, and τ_sim = 1 must mean "always".
            sim = min(1.0, max(-1.0, float(torch.nn.functional.cosine_similarity(f, self._prev, dim=0))))
            self.last_similarity = sim
            self.similarities.append(sim)
            query = sim <= self.tau_sim
        if self.reference == "previous" or query:
            self._prev = f
        self.n_queries += int(query)
        return query

    @property
    def query_rate(self) -> float:
        """Fraction of steps that queried the Instructor."""
        return self.n_queries / self.n_steps if self.n_steps else 0.0

    def stats(self) -> dict[str, float]:
        sims = np.asarray(self.similarities) if self.similarities else np.zeros(0)
        return {
            "gate/query_rate": self.query_rate,
            "gate/n_queries": float(self.n_queries),
            "gate/n_steps": float(self.n_steps),
            "gate/mean_similarity": float(sims.mean()) if sims.size else float("nan"),
        }


def build_gate(
    tau_sim: float = DEFAULT_TAU_SIM,
    backend: str = "auto",
    clip_model: str | None = None,
    policy: Any = None,
    device: str = "cpu",
    reference: str = "previous",
) -> SimilarityGate:
    """A gate with the configured features.

    Args:
        backend: "clip" (error if the model cannot be loaded), "phi", or "auto" (CLIP when
            `clip_model` is set and loads, else φ).
        clip_model: CLIP model name or local path.
        policy: the `GuidablePolicy` whose φ gives features for the "phi" backend.
    """
    if backend not in ("auto", "clip", "phi"):
        raise ValueError(f"gate backend must be 'auto', 'clip' or 'phi', got {backend!r}")
    if reference not in ("previous", "last_query"):
        raise ValueError(f"gate reference must be 'previous' or 'last_query', got {reference!r}")
    if backend in ("auto", "clip") and clip_model:
        try:
            return SimilarityGate(tau_sim=tau_sim, featurizer=ClipImageFeatures(clip_model, device), backend="clip",
                                  reference=reference)
        except Exception as err:  # noqa: BLE001
            if backend == "clip":
                raise ValueError(f"gate.clip_model={clip_model!r} could not be loaded: {err}") from err
            log.warning("CLIP model %r unavailable (%s); the gate uses frozen phi features", clip_model, err)
    elif backend == "clip":
        raise ValueError("gate backend 'clip' needs gate.clip_model (a transformers CLIP name or local path)")
    if policy is None:
        raise ValueError("the phi gate backend needs the policy whose encoder gives the features")
    return SimilarityGate(tau_sim=tau_sim, featurizer=PhiFeatures(policy), backend="phi", reference=reference)
