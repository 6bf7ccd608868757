"""The one seam GUIDES needs: `decode(encode(obs) + g)`.

Every base policy splits into an encoder φ (`phi`, observation → latent) and a decoder D (latent
→ action distribution or denoiser output). Guidance g, when given, is added element-wise to φ's
output; no tensor shape changes, so a policy trained without guidance is upgraded without any
change to its architecture. Nothing in `guides_pl.policies` imports `guides_pl.guidance`: the
guidance layer wraps a policy from outside.

Where φ ends is a choice, `inject_at` (:meth:`GuidablePolicy.set_inject_at`): each policy lists
its `injection_points`, the first being the default (what every checkpoint made before the option
existed uses). Moving the point moves parameters between φ (frozen by the GUIDES fine-tune) and
D (trained), so `encoder_parameters()` follows it; with g = 0 every point gives the base policy's
output exactly.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

ObsDict = dict[str, Tensor]


def add_guidance(latent: Tensor, guidance: Tensor | None) -> Tensor:
    """Return `latent + guidance`, broadcasting a per-sample guidance over time.

    Args:
        latent: φ's output, (B, T, D).
        guidance: None, (B, D) (same g for every frame) or (B, T, D).

    Returns:
        (B, T, D), the same shape as `latent`.
    """
    if guidance is None:
        return latent
    if guidance.dim() == 2:
        guidance = guidance.unsqueeze(1)
    if guidance.shape[0] != latent.shape[0] or guidance.shape[-1] != latent.shape[-1]:
        raise ValueError(
            f"guidance of shape {tuple(guidance.shape)} cannot be added to a latent of shape {tuple(latent.shape)}"
        )
    return latent + guidance.to(latent.dtype)


class GuidablePolicy(nn.Module, ABC):
    """A policy with an explicit encoder φ / decoder D split.

    Attributes:
        latent_dim: D, the width of φ's output and of any guidance added to it.
        obs_horizon: T_o, the number of observation frames `act` needs (history + current).
        injection_points: where g may enter (the φ/D split), default first.
        inject_at: the current one.
    """

    latent_dim: int
    obs_horizon: int
    injection_points: ClassVar[tuple[str, ...]] = ("latent",)

    @property
    def inject_at(self) -> str:
        return getattr(self, "_inject_at", self.injection_points[0])

    def set_inject_at(self, point: str | None) -> None:
        """Move the φ/D split to `point` (None: the default). Subclasses that need extra
        parameters for a point add them in :meth:`_prepare_injection` (zero-initialised, so that
        the policy acts as before)."""
        point = self.injection_points[0] if point is None else point
        if point not in self.injection_points:
            raise ValueError(
                f"inject_at={point!r} is not an injection point of {type(self).__name__}; "
                f"choose from {list(self.injection_points)}"
            )
        self._prepare_injection(point)
        self._inject_at = point

    def _prepare_injection(self, point: str) -> None:
        """Hook: build what `point` needs (nothing by default)."""

    @abstractmethod
    def encode(self, obs: ObsDict) -> Tensor:
        """φ: observations {key: (B, T_o, *shape)} → latent (B, T_o, D)."""

    @abstractmethod
    def decode(self, latent: Tensor, **kwargs: Any) -> Any:
        """D: latent (B, T_o, D) → action distribution (BC) or denoiser conditioning output (diffusion)."""

    @abstractmethod
    def compute_loss(self, batch: dict[str, Any], guidance: Tensor | None = None) -> dict[str, Tensor]:
        """The policy's own training loss on a batch, with φ(x) + g when guidance is given.

        Returns a dict with at least "loss" (a scalar)."""

    @abstractmethod
    @torch.no_grad()
    def act(self, obs_history: ObsDict, guidance: Tensor | None = None) -> Tensor:
        """Actions for rollouts: raw (unnormalized) obs {key: (B, T_o, *shape)} →
        raw actions (B, n_action_steps, A) to execute in order (n_action_steps = 1 for BC)."""

    @abstractmethod
    def encoder_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of φ (frozen during the guidance fine-tune)."""

    def encoder_modules(self) -> list[nn.Module]:
        """The largest submodules whose parameters all belong to φ (what a fine-tune that freezes
        φ keeps in eval mode: dropout off, BatchNorm statistics frozen). Parameter-free layers
        directly inside a module that mixes φ and D count as φ (the BC-Transformer's `embed_drop`
        sits beside its decoder); modules holding only D parameters keep their own dropout."""
        phi = {id(p) for p in self.encoder_parameters()}
        out: list[nn.Module] = []

        def visit(module: nn.Module) -> None:
            params = list(module.parameters())
            if not params or all(id(p) in phi for p in params):
                out.append(module)
                return
            if not any(id(p) in phi for p in params):
                return  # D only: trains as a whole
            for child in module.children():
                visit(child)

        visit(self)
        return out

    def decoder_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of D: everything that is not φ."""
        phi = {id(p) for p in self.encoder_parameters()}
        return (p for p in self.parameters() if id(p) not in phi)

    def num_parameters(self) -> int:
        """|θ|: all parameters of the base policy."""
        return sum(p.numel() for p in self.parameters())
