"""Normalization statistics of low-dim observations and actions.

Computed once from the training split by `RobomimicDataModule.setup()`; batches stay raw and the
policy normalizes with these numbers, so a checkpoint that carries them (`to_dict()`) needs no
data module at rollout time. Everything `to_dict()` returns is plain Python (lists, floats,
ints), so it survives JSON and `torch.load(weights_only=True)`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import numpy as np

ArrayT = TypeVar("ArrayT")
NormMode = Literal["mean_std", "min_max"]

ACTIONS_KEY = "actions"


@dataclass(frozen=True)
class KeyStats:
    """Per-dimension statistics of one key; each array has the key's per-frame shape, e.g. (D,)."""

    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray

    @classmethod
    def compute(cls, x: np.ndarray) -> KeyStats:
        """Statistics over the first axis of `x` (N, *shape), accumulated in float64."""
        if x.shape[0] == 0:
            raise ValueError("cannot compute normalization statistics from zero frames")
        x64 = np.asarray(x, dtype=np.float64)
        return cls(
            mean=x64.mean(axis=0).astype(np.float32),
            std=x64.std(axis=0).astype(np.float32),
            min=x64.min(axis=0).astype(np.float32),
            max=x64.max(axis=0).astype(np.float32),
        )

    def to_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name).tolist() for name in ("mean", "std", "min", "max")}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> KeyStats:
        missing = {"mean", "std", "min", "max"} - set(d)
        if missing:
            raise ValueError(f"normalization statistics lack {sorted(missing)}")
        return cls(**{name: np.asarray(d[name], dtype=np.float32) for name in ("mean", "std", "min", "max")})

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, KeyStats):
            return NotImplemented
        return all(np.array_equal(getattr(self, n), getattr(other, n)) for n in ("mean", "std", "min", "max"))


@dataclass(frozen=True)
class NormalizationStats:
    """Statistics of the training split: `obs[key]` for low-dim keys and `actions`.

    Attributes:
        obs: {key: KeyStats} for every low-dim observation key (images are scaled to [0, 1] instead).
        actions: KeyStats of the actions, shape (A,).
        num_frames: how many frames the statistics were computed from.
    """

    obs: dict[str, KeyStats]
    actions: KeyStats
    num_frames: int = 0
    eps: float = field(default=1e-6)

    @classmethod
    def compute(cls, obs: Mapping[str, np.ndarray], actions: np.ndarray) -> NormalizationStats:
        """From training frames: obs {key: (N, D)} and actions (N, A)."""
        return cls(
            obs={k: KeyStats.compute(v) for k, v in obs.items()},
            actions=KeyStats.compute(actions),
            num_frames=int(actions.shape[0]),
        )

    def __getitem__(self, key: str) -> KeyStats:
        """`stats["actions"]` or `stats[obs_key]`."""
        if key == ACTIONS_KEY:
            return self.actions
        if key not in self.obs:
            raise KeyError(f"no normalization statistics for {key!r}; known: {sorted(self.obs)} and 'actions'")
        return self.obs[key]

    def normalize(self, key: str, x: ArrayT, mode: NormMode = "mean_std") -> ArrayT:
        """Map raw `x` (..., D) (numpy or torch) to (x - mean) / std, or to [-1, 1] for "min_max"."""
        offset, scale = self._affine(key, mode, x)
        return (x - offset) / scale

    def unnormalize(self, key: str, x: ArrayT, mode: NormMode = "mean_std") -> ArrayT:
        """Inverse of `normalize`."""
        offset, scale = self._affine(key, mode, x)
        return x * scale + offset

    def _affine(self, key: str, mode: NormMode, like: Any) -> tuple[Any, Any]:
        s = self[key]
        if mode == "mean_std":
            offset, scale = s.mean, np.maximum(s.std, self.eps)
        elif mode == "min_max":
            # Constant dimensions (range 0) map to 0 rather than dividing by zero.
            offset, scale = (s.max + s.min) / 2, np.maximum((s.max - s.min) / 2, self.eps)
        else:
            raise ValueError(f"unknown normalization mode {mode!r}; use 'mean_std' or 'min_max'")
        if type(like).__module__.startswith("torch"):
            import torch

            return (
                torch.as_tensor(offset, dtype=like.dtype, device=like.device),
                torch.as_tensor(scale, dtype=like.dtype, device=like.device),
            )
        return offset.astype(np.float32), scale.astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: {"obs": {key: {"mean": [...], ...}}, "actions": {...}, "num_frames", "eps"}."""
        return {
            "obs": {k: v.to_dict() for k, v in self.obs.items()},
            "actions": self.actions.to_dict(),
            "num_frames": self.num_frames,
            "eps": self.eps,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NormalizationStats:
        if "obs" not in d or ACTIONS_KEY not in d:
            raise ValueError("normalization statistics need 'obs' and 'actions' entries")
        return cls(
            obs={k: KeyStats.from_dict(v) for k, v in d["obs"].items()},
            actions=KeyStats.from_dict(d[ACTIONS_KEY]),
            num_frames=int(d.get("num_frames", 0)),
            eps=float(d.get("eps", 1e-6)),
        )
