"""Which builder an experiment's rollout worker calls for the evaluation layer's aliases: the
method's guided policy with the experiment's diagnostics (`builder.py`). Imports nothing, so the
experiment runner maps an entry without loading torch."""

from __future__ import annotations

#: alias -> the builder with the diagnostics (`corrupt_p`, `rewrite`, `record_oracle_agreement`, ...)
ENTRIES: dict[str, str] = {
    "guided": "guides_pl.experiments.diagnostics.builder:guided",
    "reflective": "guides_pl.experiments.diagnostics.builder:reflective",
}
#: the rollout options that are diagnostics, not the method's
DIAGNOSTIC_OPTIONS = ("corrupt_p", "rewrite", "record_oracle_agreement", "agreement_every")


def experiment_entry(entry: str) -> str:
    """The builder an experiment uses for `entry` ("guided" → `builder.guided`, ...); others as given."""
    return ENTRIES.get(entry, entry)
