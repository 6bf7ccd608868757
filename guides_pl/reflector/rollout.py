"""GUIDES + Reflector as a rollout policy: the guided policy whose Instructor is wrapped by a
:class:`~guides_pl.reflector.loop.Reflector`.

Built by `PolicySpec(entry="reflective", checkpoint=<guidance .ckpt>, options={..., "reflector": {...}})`.
Every Instructor query goes through the Reflector (refined when Conf(a) < τ); at the end of a
successful episode its (condition, action) pairs are stored in the execution log, so later
episodes — and later runs, the log persists — retrieve them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from guides_pl.guidance.instructions import InstructorSource
from guides_pl.guidance.rollout_policy import GuidedRolloutPolicy
from guides_pl.guidance.rollout_policy import from_spec as guided_from_spec
from guides_pl.reflector.loop import Reflector, ReflectorConfig


class ReflectiveRolloutPolicy:
    """Delegates the rollout protocol to a `GuidedRolloutPolicy`; adds the Reflector's episode
    bookkeeping (`end_episode`) and its per-episode statistics."""

    def __init__(self, guided: GuidedRolloutPolicy, reflector: Reflector) -> None:
        self.guided, self.reflector = guided, reflector
        self.cameras = guided.cameras
        self.lazy_cameras = guided.lazy_cameras
        self.image_size = guided.image_size
        self._before = reflector.stats.summary()

    def bind_env(self, env: Any) -> None:
        """The runner's env: the guided policy renders the Instructor's camera through it."""
        self.guided.bind_env(env)

    def reset(self) -> None:
        self.reflector.reset()
        self.guided.reset()
        self._before = self.reflector.stats.summary()

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.guided(obs)

    def start_episode(self, index: int, seed: int) -> None:
        """Per-episode seeding of the guided policy's source (e.g. a shadow oracle's expert style)."""
        self.guided.start_episode(index, seed)

    def episode_steps(self) -> dict[str, list] | None:
        """The guided policy's per-step records (an experiment's oracle agreement), or None."""
        return self.guided.episode_steps()

    def end_episode(self, success: bool) -> None:
        self.reflector.end_episode(bool(success))

    def episode_stats(self) -> dict[str, float]:
        stats = dict(self.guided.episode_stats())
        now, before = self.reflector.stats.summary(), self._before
        for key in ("steps", "triggered", "reprompted", "no_examples", "changed", "extra_time_s"):
            stats[f"reflector_{key}"] = float(now[key] - before[key])
        s = self.reflector.stats
        n_b, n_a = int(before["steps"]), int(now["steps"])
        # confidences of this episode's queries (the stats keep one entry per triggered query)
        trig_b, trig_a = int(before["triggered"]), int(now["triggered"])
        if trig_a > trig_b:
            stats["reflector_conf_before"] = float(np.nanmean(s.conf_before[trig_b:trig_a]))
            stats["reflector_conf_after"] = float(np.nanmean(s.conf_after[trig_b:trig_a]))
        stats["reflector_trigger_rate"] = (trig_a - trig_b) / (n_a - n_b) if n_a > n_b else 0.0
        stats["reflector_tau"] = float(self.reflector.trigger.tau)  # the number, also when calibrated at build
        return stats


def from_spec(checkpoint: str | None, reflector: Mapping[str, Any] | str, **options: Any) -> ReflectiveRolloutPolicy:
    """Builder for `PolicySpec(entry="reflective")`: `options` are those of
    `guides_pl.guidance.rollout_policy.from_spec` (source must be "instructor"); `reflector` is a
    `ReflectorConfig` mapping, a YAML/JSON file, or an execution-log path."""
    if options.get("source", "instructor") != "instructor":
        raise ValueError(f"the Reflector refines Instructor answers: source must be 'instructor', got {options['source']!r}")
    guided = guided_from_spec(checkpoint, **options)
    if not isinstance(guided.source, InstructorSource):
        raise ValueError(f"{checkpoint}: the Reflector needs a GUIDES checkpoint with an Instructor source")
    cfg = ReflectorConfig.load(dict(reflector) if isinstance(reflector, Mapping) else reflector)
    refl = cfg.build(guided.source.instructor)
    guided.source.instructor = refl  # same generate() interface; answers refined when unsure
    return ReflectiveRolloutPolicy(guided, refl)
