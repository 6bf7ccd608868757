"""Rollout evaluation in robosuite: the runner and its worker processes, rollout policies, the
`RolloutEvaluation` Lightning callback, success statistics and reports.

Names are imported on first use (the callback pulls in Lightning, the runner robosuite).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "run_rollouts": "rollout", "RolloutConfig": "rollout",
    "PolicySpec": "specs", "build_policy": "specs", "env_args_from_checkpoint": "specs",
    "env_args_from_dataset": "specs", "MissingEnvMetadata": "specs",
    "EpisodeResult": "results", "RolloutResult": "results", "WorkerEvent": "results",
    "GuidablePolicyRollout": "rollout_policy", "DemoReplayPolicy": "rollout_policy",
    "SuccessRate": "metrics", "wilson_interval": "metrics",
    "RolloutEvaluation": "callback",
    "format_table": "report", "write_json": "report", "plot_success": "report",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
