"""Normalization that travels with the policy.

The policy owns normalization (see docs/architecture.md): batches and rollout observations are
raw, and a :class:`Normalizer` with buffers maps them into the network's space and back. Because
the statistics are buffers, they live in every `state_dict` and checkpoint, so a policy rebuilt
from a checkpoint needs no data module.

Every field is an affine map ``x_n = (x - offset) * scale``; modes differ only in how `offset`
and `scale` are derived from statistics:

* ``"gaussian"``: z-score with the mean and std (robomimic's ``hdf5_normalize_obs``);
* ``"minmax"``: the data range onto [-1, 1] (Diffusion Policy's action normalization, and what
  robomimic's tanh-squashed GMM means need);
* ``"identity"``: no change (robomimic 0.3 never normalizes actions).

Images are never normalized here: they arrive as floats in [0, 1], as robomimic's encoders expect.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor, nn

MODES = ("gaussian", "minmax", "identity")
ACTION_FIELD = "actions"
_EPS = 1e-6


class _Affine(nn.Module):
    """One field's `(x - offset) * scale`, with buffers of the field's shape."""

    def __init__(self, offset: Tensor, scale: Tensor, mode: str) -> None:
        super().__init__()
        self.mode = mode
        self.register_buffer("offset", offset.float().clone())
        self.register_buffer("scale", scale.float().clone())

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.offset.to(x.dtype)) * self.scale.to(x.dtype)

    def inverse(self, x: Tensor) -> Tensor:
        return x / self.scale.to(x.dtype) + self.offset.to(x.dtype)


def _as_tensor(value: Any, field: str, name: str, shape: tuple[int, ...]) -> Tensor:
    t = torch.as_tensor(value, dtype=torch.float32)
    expected = 1
    for n in shape:
        expected *= int(n)
    if t.numel() != expected:
        raise ValueError(
            f"normalization stats for {field!r}: {name!r} has {t.numel()} values, expected shape {shape}"
        )
    return t.reshape(shape)


def _field_affine(field: str, stats: Mapping[str, Any], shape: tuple[int, ...], mode: str) -> _Affine:
    if mode not in MODES:
        raise ValueError(f"unknown normalization mode {mode!r} for {field!r}; expected one of {MODES}")
    zeros, ones = torch.zeros(shape), torch.ones(shape)
    if mode == "identity":
        return _Affine(zeros, ones, mode)
    if mode == "gaussian":
        for name in ("mean", "std"):
            if name not in stats:
                raise KeyError(f"normalization stats for {field!r} lack {name!r} (needed by mode 'gaussian')")
        mean = _as_tensor(stats["mean"], field, "mean", shape)
        std = _as_tensor(stats["std"], field, "std", shape)
        # Constant dimensions (std 0) pass through centred instead of blowing up.
        return _Affine(mean, 1.0 / torch.where(std < _EPS, torch.ones_like(std), std), mode)
    for name in ("min", "max"):
        if name not in stats:
            raise KeyError(f"normalization stats for {field!r} lack {name!r} (needed by mode 'minmax')")
    lo = _as_tensor(stats["min"], field, "min", shape)
    hi = _as_tensor(stats["max"], field, "max", shape)
    half = (hi - lo) / 2.0
    return _Affine((hi + lo) / 2.0, 1.0 / torch.where(half < _EPS, torch.ones_like(half), half), mode)


def stats_to_dict(stats: Any) -> dict[str, Any]:
    """Accept the data module's `stats` object (anything with `to_dict()`) or a plain dict.

    Accepted layouts: ``{"obs": {key: {...}}, "actions": {...}}`` or flat ``{key: {...},
    "actions": {...}}``; each entry holds some of ``mean``, ``std``, ``min``, ``max``.
    """
    if stats is None:
        return {}
    if hasattr(stats, "to_dict"):
        stats = stats.to_dict()
    if not isinstance(stats, Mapping):
        raise TypeError(f"normalization stats must be a mapping or have to_dict(), got {type(stats).__name__}")
    out: dict[str, Any] = {}
    for key, value in stats.items():
        if key == "obs" and isinstance(value, Mapping):
            out.update(value)
        else:
            out[key] = value
    return out


class Normalizer(nn.Module):
    """Per-field affine normalization of low-dim observations and actions.

    Obs tensors are `(..., *shape)`; actions `(..., A)`. Fields not registered (images, keys
    without statistics) pass through unchanged.
    """

    def __init__(self, fields: Mapping[str, _Affine] | None = None) -> None:
        super().__init__()
        self.fields = nn.ModuleDict(dict(fields or {}))

    @classmethod
    def from_stats(
        cls,
        stats: Any,
        shape_meta: Mapping[str, Any],
        obs_mode: str = "gaussian",
        action_mode: str = "minmax",
    ) -> Normalizer:
        """Build from the data module's statistics.

        Args:
            stats: see :func:`stats_to_dict`; `None` gives an identity normalizer.
            shape_meta: ``{"obs": {key: shape}, "action_dim": A}``.
            obs_mode / action_mode: one of ``MODES``; images are always left alone.
        """
        flat = stats_to_dict(stats)
        fields: dict[str, _Affine] = {}
        for key, shape in shape_meta["obs"].items():
            if _is_image(key, shape):
                continue
            mode = obs_mode if key in flat else "identity"
            fields[key] = _field_affine(key, flat.get(key, {}), tuple(shape), mode)
        a_dim = int(shape_meta["action_dim"])
        mode = action_mode if ACTION_FIELD in flat else "identity"
        fields[ACTION_FIELD] = _field_affine(ACTION_FIELD, flat.get(ACTION_FIELD, {}), (a_dim,), mode)
        return cls(fields)

    @classmethod
    def identity(cls, shape_meta: Mapping[str, Any]) -> Normalizer:
        return cls.from_stats(None, shape_meta)

    def normalize_obs(self, obs: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """{key: (B, T, *shape)} raw → normalized (images and unknown keys unchanged)."""
        return {k: (self.fields[k](v) if k in self.fields else v) for k, v in obs.items()}

    def normalize_actions(self, actions: Tensor) -> Tensor:
        """(..., A) raw → normalized."""
        return self.fields[ACTION_FIELD](actions) if ACTION_FIELD in self.fields else actions

    def unnormalize_actions(self, actions: Tensor) -> Tensor:
        """(..., A) normalized → raw."""
        return self.fields[ACTION_FIELD].inverse(actions) if ACTION_FIELD in self.fields else actions

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description: {field: {"mode", "offset", "scale"}} (for checkpoint metadata)."""
        return {
            k: {"mode": m.mode, "offset": m.offset.flatten().tolist(), "scale": m.scale.flatten().tolist(),
                "shape": list(m.offset.shape)}
            for k, m in self.fields.items()
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Normalizer:
        """Inverse of :meth:`to_dict`."""
        fields = {}
        for k, d in data.items():
            shape = tuple(d["shape"])
            fields[k] = _Affine(
                torch.tensor(d["offset"], dtype=torch.float32).reshape(shape),
                torch.tensor(d["scale"], dtype=torch.float32).reshape(shape),
                d["mode"],
            )
        return cls(fields)


def _is_image(key: str, shape: Any) -> bool:
    from guides_pl.data.schema import is_image_key

    return is_image_key(key) or len(tuple(shape)) == 3
