"""Base policies with the GUIDES seam (`decode(encode(obs) + g)`), their Lightning modules and
checkpoint loading.

Heavy modules (lightning, robomimic, diffusers) are imported on first attribute access, so
`import guides_pl.policies` stays cheap for layers that only need `guidable`.
"""

from __future__ import annotations

import importlib
from typing import Any

from guides_pl.policies.guidable import GuidablePolicy, add_guidance

_LAZY = {
    "BasePolicyModule": "guides_pl.policies.module",
    "Normalizer": "guides_pl.policies.normalizer",
    "BCTransformerConfig": "guides_pl.policies.configuration_bc_transformer",
    "BCTransformerPolicy": "guides_pl.policies.modeling_bc_transformer",
    "BCTransformerModule": "guides_pl.policies.lightning_modules",
    "DiffusionConfig": "guides_pl.policies.configuration_diffusion",
    "DiffusionPolicy": "guides_pl.policies.modeling_diffusion",
    "DiffusionPolicyModule": "guides_pl.policies.lightning_modules",
    "load_policy": "guides_pl.policies.checkpoint",
    "load_policy_module": "guides_pl.policies.checkpoint",
    "LoadedPolicy": "guides_pl.policies.checkpoint",
    "CheckpointError": "guides_pl.policies.checkpoint",
    "register_policy": "guides_pl.policies.registry",
}

__all__ = ["GuidablePolicy", "add_guidance", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'guides_pl.policies' has no attribute {name!r}")
