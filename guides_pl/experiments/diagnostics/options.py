"""Typed rollout options of an experiment arm: the method's (`GuidedRolloutConfig`) plus the
diagnostics the experiment's builders take (`builder.guided` / `builder.reflective`) and the
Reflector of a GUIDES + Reflector arm. Imports nothing heavy (no torch)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from guides_pl.guidance.rollout_config import GuidedRolloutConfig


@dataclass
class ExperimentRolloutConfig(GuidedRolloutConfig):
    """An arm's `rollout:` (and the experiment's `rollout_policy:`).

    Attributes:
        corrupt_p: each answer replaced by a wrong label with this probability (`corrupt.py`).
        record_oracle_agreement: the expert oracle as a shadow labeler (`oracle_agreement.py`).
        agreement_every: record the agreement every k-th control step.
        rewrite: `[[pattern, replacement], ...]` applied to every answer (`rewrite.py`).
        reflector: a `ReflectorConfig` mapping, a YAML/JSON file or an execution-log path: the arm
            is GUIDES + Reflector (`guides_pl.reflector.rollout.from_spec`).
    """

    corrupt_p: float = 0.0
    record_oracle_agreement: bool = False
    agreement_every: int = 1
    rewrite: list[list[str]] | None = None
    reflector: dict[str, Any] | str | None = None
