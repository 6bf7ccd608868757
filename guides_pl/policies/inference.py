"""The names rollouts used before the one loader: :func:`load_inference_policy` is
:func:`guides_pl.policies.checkpoint.load_policy` (the base policy without Lightning) and
:class:`InferencePolicy` its :class:`~guides_pl.policies.checkpoint.LoadedPolicy`."""

from __future__ import annotations

from guides_pl.policies.checkpoint import LoadedPolicy as InferencePolicy
from guides_pl.policies.checkpoint import load_policy as load_inference_policy

__all__ = ["InferencePolicy", "load_inference_policy"]
