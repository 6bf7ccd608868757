"""Records of a rollout run: one `EpisodeResult` per episode, a `RolloutResult` per run.

Plain dataclasses of builtins so they cross process boundaries (pickle) and JSON unchanged.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from guides_pl.stats import wilson_interval

# Episode end reasons. Anything else is "<kind>: <message>" for errors, e.g. "env_error: ...".
REASON_SUCCESS = "success"
REASON_HORIZON = "horizon"
REASON_DONE = "env_done"
REASON_NAN_ACTION = "nan_action"
REASON_POLICY_ERROR = "policy_error"
REASON_ENV_ERROR = "env_error"
REASON_NO_ENV_METADATA = "no_env_metadata"
REASON_WORKER_CRASHED = "worker_crashed"
REASON_TIMEOUT = "timeout"


class RolloutConfigError(ValueError):
    """An episode could not run for a configuration reason (its policy or env cannot be built):
    the run stops before the next episode instead of recording the rest as failures."""


@dataclass
class EpisodeResult:
    """One episode. Times are wall-clock seconds summed over the episode's steps.

    `time_policy_s` excludes `time_instructor_s` (the Instructor's share, when the rollout
    policy reports one), so env + policy + instructor add up to the step loop's time.

    `config_error`: the episode could not start because the policy or the env could not be
    built (a configuration error, the same for every episode), not because the policy failed.

    `steps` (the rollout policy's `episode_steps()`; an experiment's guided arm recording the
    expert oracle's agreement, `guides_pl.experiments.diagnostics.oracle_agreement`): per recorded
    step, `t`, `instruction` (what the policy got), `oracle` (the expert oracle's label), `agree`
    and `agree_exact` (bool), lists of equal length.
    """

    index: int
    seed: int
    success: bool = False
    episode_return: float = 0.0
    length: int = 0
    reason: str = ""
    time_env_s: float = 0.0
    time_policy_s: float = 0.0
    time_instructor_s: float = 0.0
    time_total_s: float = 0.0
    guidance: dict[str, float] | None = None
    attempts: int = 1
    worker: int = -1
    video: str | None = None
    steps: dict[str, list] | None = None
    config_error: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EpisodeResult:
        return cls(**data)

    @property
    def failed_by_error(self) -> bool:
        """True when the episode ended because something broke, not because the policy failed."""
        return self.reason not in (REASON_SUCCESS, REASON_HORIZON, REASON_DONE)


@dataclass
class WorkerEvent:
    """A worker that died or hung and was replaced; `episode` was rerun on a fresh worker."""

    worker: int
    pid: int
    episode: int
    kind: str  # "crashed" | "timeout"
    exitcode: int | None
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _mean(values: list[float]) -> float:
    return float(sum(values) / len(values)) if values else math.nan


@dataclass
class RolloutResult:
    """All episodes of one run plus how the run went (workers replaced, wall time)."""

    task: str
    env_name: str
    episodes: list[EpisodeResult]
    horizon: int
    seed: int
    n_workers: int
    wall_time_s: float = 0.0
    worker_events: list[WorkerEvent] = field(default_factory=list)
    policy: dict[str, Any] = field(default_factory=dict)

    @property
    def n_episodes(self) -> int:
        return len(self.episodes)

    @property
    def n_success(self) -> int:
        return sum(e.success for e in self.episodes)

    @property
    def success_rate(self) -> float:
        return self.n_success / self.n_episodes if self.episodes else math.nan

    @property
    def success_interval(self) -> tuple[float, float]:
        """Wilson 95% interval of the success rate."""
        return wilson_interval(self.n_success, self.n_episodes)

    def summary(self) -> dict[str, Any]:
        """Aggregates over episodes: rates, means, the per-step time split, guidance stats."""
        eps = self.episodes
        steps = sum(e.length for e in eps)
        lo, hi = self.success_interval
        out: dict[str, Any] = {
            "task": self.task,
            "env_name": self.env_name,
            "episodes": self.n_episodes,
            "successes": self.n_success,
            "success_rate": self.success_rate,
            "success_ci95": [lo, hi],
            "mean_return": _mean([e.episode_return for e in eps]),
            "mean_length": _mean([float(e.length) for e in eps]),
            "errors": sum(e.failed_by_error for e in eps),
            "reasons": _count([e.reason.split(":")[0] for e in eps]),
            "worker_restarts": len(self.worker_events),
            "wall_time_s": self.wall_time_s,
            "episodes_per_s": self.n_episodes / self.wall_time_s if self.wall_time_s > 0 else math.nan,
            "steps": steps,
        }
        if steps:
            out["time_per_step_ms"] = {
                "env": 1e3 * sum(e.time_env_s for e in eps) / steps,
                "policy": 1e3 * sum(e.time_policy_s for e in eps) / steps,
                "instructor": 1e3 * sum(e.time_instructor_s for e in eps) / steps,
            }
        agree = [bool(a) for e in eps if e.steps for a in e.steps.get("agree", [])]
        if agree:  # pooled over steps: the instruction source's on-policy accuracy
            out["instruction_agreement"] = sum(agree) / len(agree)
            out["oracle_steps"] = len(agree)
            exact = [bool(a) for e in eps if e.steps for a in e.steps.get("agree_exact", [])]
            if exact:  # the whole instruction, not only its phase verb
                out["instruction_agreement_exact"] = sum(exact) / len(exact)
        guided = [e.guidance for e in eps if e.guidance]
        if guided:
            keys = sorted({k for g in guided for k in g})
            out["guidance"] = {k: _mean([float(g[k]) for g in guided if k in g]) for k in keys}
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "summary": self.summary(),
            "horizon": self.horizon,
            "seed": self.seed,
            "n_workers": self.n_workers,
            "policy": self.policy,
            "worker_events": [w.to_dict() for w in self.worker_events],
            "episodes": [e.to_dict() for e in self.episodes],
        }


def _count(items: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in items:
        out[item] = out.get(item, 0) + 1
    return dict(sorted(out.items()))
