"""Instruction rewriting: an instruction source whose answers pass through regex substitutions.

An ablation tool for what an instruction's *text* carries beyond its phase. On StackNarrow the
tiny Instructor's approach answers drop the labeler's direction clause ("Approach the red cube
with the gripper open, and." where the training label says "..., moving forward and right.");
the arm below gives the expert oracle's answers the same form, so the oracle's phase timing
meets the Instructor's text::

    - {name: expert_oracle_nodir, train_from: guides,
       rollout: {source: expert_oracle, rewrite: [[', moving [a-z]+( and [a-z]+)*\\.$', ', and.']]}}

Substitutions are `re.sub(pattern, replacement, text)` applied in order, to every answer the
wrapped source gives (the gate still decides when it is asked). Each episode's `guidance` stats
count the answers a rule changed (`rewritten_rate`). Agreement with the expert oracle is scored
on the phase verb (`guidance.oracle.instructions_agree`), so a rewrite that keeps the verb keeps it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

from guides_pl.guidance.instructions import InstructionSource, WrappedSource


def compile_rules(rules: Sequence[Sequence[str]] | Mapping[str, str]) -> list[tuple[re.Pattern[str], str]]:
    """`[[pattern, replacement], ...]` (or {pattern: replacement}) as compiled rules, in order.

    Raises ValueError naming the rule for a malformed entry or an invalid regex."""
    items = list(rules.items()) if isinstance(rules, Mapping) else list(rules)
    out: list[tuple[re.Pattern[str], str]] = []
    for i, rule in enumerate(items):
        if isinstance(rule, (str, bytes)) or len(rule) != 2 or not all(isinstance(x, str) for x in rule):
            raise ValueError(f"rewrite rule {i}: expected [pattern, replacement] (two strings), got {rule!r}")
        try:
            out.append((re.compile(rule[0]), rule[1]))
        except re.error as err:
            raise ValueError(f"rewrite rule {i}: invalid regex {rule[0]!r}: {err}") from err
    if not out:
        raise ValueError("rewrite: no rules given")
    return out


class RewrittenSource(WrappedSource):
    """`inner`'s answer with `rules` applied (`re.sub`, in order).

    Args:
        inner: the wrapped instruction source (the Instructor, the expert oracle, a corrupted one).
        rules: `[[pattern, replacement], ...]`, see :func:`compile_rules`.
    """

    def __init__(self, inner: InstructionSource, rules: Sequence[Sequence[str]] | Mapping[str, str]) -> None:
        super().__init__(inner)
        self.rules = compile_rules(rules)
        self.rewritten = 0

    def rewrite(self, text: str) -> str:
        for pattern, replacement in self.rules:
            text = pattern.sub(replacement, text)
        return text

    def reset(self) -> None:
        super().reset()
        self.rewritten = 0

    def _answer(self, text: str, task: str) -> str:
        out = self.rewrite(text)
        self.rewritten += int(out != text)
        return out

    def _own_stats(self) -> dict[str, float]:
        return {"rewritten_queries": float(self.rewritten),
                "rewritten_rate": self.rewritten / self.queries if self.queries else 0.0}


def rewrite_source(source: InstructionSource | None,
                   rules: Sequence[Sequence[str]] | Mapping[str, str] | None) -> InstructionSource | None:
    """The hook of `rollout_policy.from_spec`: `source` wrapped when rules are given."""
    if source is None or not rules:
        return source
    return RewrittenSource(source, rules)
