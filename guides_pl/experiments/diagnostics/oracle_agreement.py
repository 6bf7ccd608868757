"""On-policy instruction accuracy: the expert oracle as a shadow labeler beside any instruction source.

:class:`AgreementRecorder` wraps the outermost instruction source of a guided rollout policy
(`GuidedRolloutPolicy.wrap_source`). It passes every answer through unchanged and, through the
source hooks the rollout policy calls at each control step (`observe(obs)` before the step,
`end_step()` after its action), records every `every`-th step the instruction the policy held, the
expert oracle's label there (`guides_pl.guidance.oracle.ExpertOracle`: a look-ahead of `horizon`
env steps, the env restored after it, so the rollout does not depend on the recording) and whether
the two agree: by phase verb (`agree`, `instructions_agree`) and as whole texts (`agree_exact`).
`episode_steps()` gives the records (the runner stores them in `EpisodeResult.steps`;
`guides-pl analyze agreement` reads them), `episode_stats()` the episode's
`instruction_agreement` / `instruction_agreement_exact`, the shadow's look-ahead time
`oracle_time_s` and, for an oracle labelling new attempts, `oracle_recovered`.

Behind a Reflector (issue 34) the recorder also checks every answer the reflection changed (the
source's `revision`: the Instructor's own answer before it): at that step, recorded or not, the
oracle labels the scene and the episode's stats count the changed answers (`revised_checked`),
those that agree with the oracle after the change (`revised_agree`, whole text
`revised_agree_exact`) and before it (`revised_before_agree`). These steps stay out of `steps`,
so the agreement above is still that of every `every`-th step.

When the oracle is the source's own (source "expert_oracle", possibly corrupted or rewritten), it
sees each step through the source and is not observed twice; its label at a step it was asked is
the answer it gave (computed once per step), so a corrupted oracle's agreement is the sweep's
instruction accuracy.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from guides_pl.guidance.instructions import InstructionSource, WrappedSource
from guides_pl.guidance.oracle import ExpertOracle, instructions_agree

_KEYS = ("t", "instruction", "oracle", "agree", "agree_exact")


class AgreementRecorder(WrappedSource):
    """`inner` unchanged, with the oracle's label and the agreement recorded every `every`-th step.

    Args:
        inner: the instruction source the policy queries (with its own wrappers).
        oracle: the expert oracle that labels the steps.
        every: record every k-th control step (1: every step; each record costs one look-ahead
            unless the oracle is the source and was just asked).
        own: the oracle is `inner`'s own (the source, or the one under its wrappers): it observes
            and resets through `inner`, and is bound, reset and seeded only once.
    """

    def __init__(self, inner: InstructionSource, oracle: ExpertOracle, every: int = 1, own: bool = False) -> None:
        if int(every) < 1:
            raise ValueError(f"agreement_every must be >= 1, got {every}")
        super().__init__(inner)
        self.oracle, self.every, self.own = oracle, int(every), bool(own)
        self.instruction: str | None = None  # the last answer: what the policy holds until the next query
        self._steps: dict[str, list] = {k: [] for k in _KEYS}
        self._t = 0
        self._revised_from: str | None = None  # set by this step's query when a Reflector changed it
        self._revisions: list[tuple[bool, bool, bool]] | None = None  # (after, after exact, before)

    def _answer(self, text: str, task: str) -> str:
        self.instruction = text
        if self._revisions is None and getattr(self.inner, "reflects", False):  # an Instructor source behind a Reflector
            self._revisions = []
        if self._revisions is not None:
            self._revised_from = self.inner.revision
        return text

    def _inner_hook(self, name: str, *args: Any) -> None:
        fn = getattr(self.inner, name, None)
        if fn is not None:
            fn(*args)

    def bind_env(self, env: Any) -> None:
        if not self.own:
            self.oracle.bind_env(env)
        self._inner_hook("bind_env", env)

    def observe(self, obs: Mapping[str, np.ndarray]) -> None:
        if not self.own:
            self.oracle.observe(obs)
        self._inner_hook("observe", obs)

    def end_step(self) -> None:
        """After the step's action: the record of this step, when it is a recorded one, and the
        check of an answer the Reflector changed at this step."""
        label = None
        if self._revised_from is not None and self._revisions is not None:
            label = self.oracle.text()
            self._revisions.append((instructions_agree(self.instruction, label, self.oracle.field),
                                    self.instruction is not None and self.instruction.strip() == label.strip(),
                                    instructions_agree(self._revised_from, label, self.oracle.field)))
            self._revised_from = None
        if self._t % self.every == 0:
            if label is None:  # computed once per step: the source's own answer when it is the oracle
                label = self.oracle.text()
            self._steps["t"].append(self._t)
            self._steps["instruction"].append(self.instruction)
            self._steps["oracle"].append(label)
            self._steps["agree"].append(instructions_agree(self.instruction, label, self.oracle.field))
            # the whole text as well: a phase verb can be right while the rest (a direction) is lost
            self._steps["agree_exact"].append(self.instruction is not None
                                              and self.instruction.strip() == label.strip())
        self._t += 1
        self._inner_hook("end_step")

    def reset(self) -> None:
        super().reset()
        if not self.own:
            self.oracle.reset()
        self.instruction = None
        self._steps = {k: [] for k in _KEYS}
        self._t = 0
        self._revised_from = None
        self._revisions = None

    def start_episode(self, index: int, seed: int) -> None:
        super().start_episode(index, seed)
        if self.oracle is not self.inner:  # the expert's style, drawn from the episode seed
            self.oracle.start_episode(index, seed)

    def episode_steps(self) -> dict[str, list]:
        """Per recorded step of the last episode: `t`, the instruction the policy held, the
        oracle's label, `agree` (phase verb) and `agree_exact` (whole text)."""
        return {k: list(v) for k, v in self._steps.items()}

    def _own_stats(self) -> dict[str, float]:
        stats: dict[str, float] = {}
        if self._steps["agree"]:
            stats["instruction_agreement"] = float(np.mean(self._steps["agree"]))
            stats["instruction_agreement_exact"] = float(np.mean(self._steps["agree_exact"]))
            if self.oracle is not self.inner:  # shadow time: neither the policy's nor the source's
                stats["oracle_time_s"] = self.oracle.time_s
        if self._revisions is not None:  # behind a Reflector: its changed answers against the oracle
            rev = self._revisions
            stats.update(revised_checked=float(len(rev)), revised_agree=float(sum(r[0] for r in rev)),
                         revised_agree_exact=float(sum(r[1] for r in rev)),
                         revised_before_agree=float(sum(r[2] for r in rev)))
        if self.oracle.recover:  # answers changed by a new attempt (a dropped object)
            stats["oracle_recovered"] = float(self.oracle.n_recovered)
        return stats
