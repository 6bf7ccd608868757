"""Where an instruction source and the expert oracle disagree, on-policy (issue 18).

A guided arm rolled out with `record_oracle_agreement: true` stores, per episode, the instruction
the policy got and the expert oracle's label at the same recorded steps
(`episodes[i].steps = {t, instruction, oracle, agree}` in its `rollouts.json`). The pooled
agreement rate (`instruction_agreement`) says how often they agree; this module says *where*: the
confusion matrix of phase verbs (rows: the oracle's, columns: the instruction's), per-verb recall,
and the instruction the failed episodes ended on.

`guides-pl analyze agreement runs/experiments/headline_stack/guides/seed_*/rollouts.json --out F`.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from guides_pl.atomic import atomic_write_bytes
from guides_pl.instructor.labelers import action_verb

UNPARSED = "(none)"  # an instruction or label with no known phase verb


def _verb(text: str | None) -> str:
    return (action_verb(text) if text else None) or UNPARSED


def load_steps(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The episodes (with `steps` records) of several rollouts.json files; a malformed file, or one
    whose episodes have no step records, is a ValueError naming it and the field (roll the arm out
    with record_oracle_agreement)."""
    from guides_pl.experiments.inputs import load_rollouts_with_steps

    episodes = []
    for path, all_eps in load_rollouts_with_steps(paths):
        eps = [e for e in all_eps if isinstance(e.get("steps"), dict)]
        if not eps:
            raise ValueError(f"{path}: field 'episodes[].steps' missing: no per-step record of the oracle "
                             "(roll the arm out with record_oracle_agreement: true)")
        episodes += [{**e, "_source": str(path)} for e in eps]
    return episodes


def agreement_table(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Confusion of phase verbs over every recorded step, per-verb recall, and the last
    instruction of the failed episodes."""
    confusion: Counter[tuple[str, str]] = Counter()
    last_failed: Counter[str] = Counter()
    for e in episodes:
        s = e["steps"]
        for instruction, label in zip(s.get("instruction", []), s.get("oracle", []), strict=True):
            confusion[(_verb(label), _verb(instruction))] += 1
        if not e.get("success") and s.get("instruction"):
            last_failed[_verb(s["instruction"][-1])] += 1
    verbs = sorted({v for pair in confusion for v in pair})
    rows = {o: {i: confusion[(o, i)] for i in verbs} for o in verbs}
    steps = sum(confusion.values())
    agree = sum(confusion[(v, v)] for v in verbs if v != UNPARSED)
    recall = {o: (rows[o][o] / sum(rows[o].values())) if sum(rows[o].values()) else None for o in verbs}
    return {"verbs": verbs, "confusion": rows, "steps": steps, "agreement": agree / steps if steps else None,
            "recall": recall, "episodes": len(episodes), "failed": sum(not e.get("success") for e in episodes),
            "failed_last_instruction": dict(last_failed.most_common())}


def format_agreement(table: dict[str, Any]) -> str:
    verbs = table["verbs"]
    out = [f"{table['steps']} recorded steps of {table['episodes']} episodes; the instruction's phase verb = the "
           f"oracle's on {100 * (table['agreement'] or 0):.1f}%. Rows: the oracle's verb; columns: the instruction's.",
           "", "| oracle \\ instruction | " + " | ".join(verbs) + " | steps | recall |",
           "|---|" + "---|" * (len(verbs) + 2)]
    for o in verbs:
        n = sum(table["confusion"][o].values())
        r = table["recall"][o]
        out.append(f"| **{o}** | " + " | ".join(str(table["confusion"][o][i]) for i in verbs)
                   + f" | {n} | {'—' if r is None else f'{100 * r:.0f}%'} |")
    last = ", ".join(f"{v} {n}" for v, n in table["failed_last_instruction"].items()) or "—"
    out += ["", f"Failed episodes: {table['failed']} of {table['episodes']}; their last recorded instruction: {last}."]
    return "\n".join(out)


def write_agreement(table: dict[str, Any], prefix: str | Path) -> dict[str, Path]:
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    paths = {"json": prefix.with_suffix(".json"), "md": prefix.with_suffix(".md")}
    atomic_write_bytes(paths["json"], json.dumps(table, indent=2).encode())
    atomic_write_bytes(paths["md"], (format_agreement(table) + "\n").encode())
    return paths
