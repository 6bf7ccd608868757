"""Typed rollout-policy options: what `guides_pl.guidance.rollout_policy.from_spec` takes (the
method's knobs), as dataclasses a config parser (jsonargparse, as `fit`'s LightningCLI) checks
field by field.

An experiment parses its `rollout_policy:` and every arm's `rollout:` against a subclass with the
experiment's diagnostics and the Reflector
(`guides_pl.experiments.diagnostics.options.ExperimentRolloutConfig`), so an unknown option or a
wrong type is refused with its dotted name before any work; the options still reach the builders
as the plain keyword arguments the config set (nothing filled in: the cached rollouts' input
digests stay what they were). This module imports nothing heavy (no torch), so a parser can be
built without loading a policy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

#: the instruction sources `from_spec` builds (`guides_pl.guidance.rollout_policy.SOURCES`, then its
#: `SOURCE_ALIASES`; a test keeps them equal)
SourceName = Literal["instructor", "demo_oracle", "expert_oracle", "random", "fixed", "none", "oracle"]


@dataclass
class InstructorOptions:
    """`guides_pl.guidance.instructions.load_instructor`'s options (and the camera it sees).

    Attributes:
        checkpoint: a saved Instructor folder, archive or `zoo:NAME`.
        camera: the camera whose frame the Instructor reads.
        zero_shot: the Instructor VLM without the motion fine-tune (then `model_name_or_path`,
            `vocab_from`, `image_size`, `seed` build it).
    """

    checkpoint: str | None = None
    camera: str | None = "agentview"
    zero_shot: bool = False
    model_name_or_path: str | None = None
    vocab_from: str | None = None
    image_size: int | None = None
    seed: int = 0


@dataclass
class OracleOptions:
    """`guides_pl.guidance.oracle.build_expert_oracle`'s options (see `ExpertOracle`)."""

    window: int = 5
    horizon: int | None = None
    check_restore: bool = True
    labeler: str | None = None
    every_step: bool = True
    recover: bool = False
    hindsight: bool = False
    variety: float | None = None


@dataclass
class GuidedRolloutConfig:
    """The options of a guided rollout policy: `from_spec`'s keyword arguments but the checkpoint
    (a test keeps the two in step)."""

    source: SourceName = "instructor"
    instructor: InstructorOptions = field(default_factory=InstructorOptions)
    dataset: str | list[str] | None = None
    instruction: str | None = None
    task: str | None = None
    tau_sim: float = 0.95
    gate: Literal["auto", "clip", "phi"] = "auto"
    clip_model: str | None = None
    gate_camera: str = "agentview"
    gate_reference: Literal["previous", "last_query"] = "previous"
    n_action_steps: int | None = None
    image_size: int = 84
    seed: int = 0
    device: str = "cpu"
    oracle: OracleOptions = field(default_factory=OracleOptions)
