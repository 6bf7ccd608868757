"""Parse a VLM answer into (chain of thought, Condition, Next Action); survives any text.

Rollout loops and labelers call this on whatever a model returns, so it never raises: malformed
output gives `ParsedInstruction(parsed=False, ...)` with the raw text kept for inspection.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

# Tolerates markdown emphasis, numbering, case and fields run into one line:
# "1. **Condition:**", "next action -", "... cube. Next Action : Lift ...".
_FIELD = r"(?:^|(?<=[\s.;,!?>*_]))[ \t>#*_\-]*(?:\d+[.)][ \t]*)?[*_]*{name}[*_]*[ \t]*[:\-][*_]*[ \t]*"
_CONDITION_RE = re.compile(_FIELD.format(name=r"condition"), re.IGNORECASE)
_ACTION_RE = re.compile(_FIELD.format(name=r"next[ \t_]*action"), re.IGNORECASE)
_MAX_FIELD_CHARS = 500


@dataclass(frozen=True)
class ParsedInstruction:
    """One parsed answer. `parsed` is False when either field is missing or empty."""

    condition: str
    next_action: str
    chain_of_thought: str
    parsed: bool
    raw: str


def _clean(text: str) -> str:
    text = text.strip().strip("*_`\"' \t")
    text = re.sub(r"\s+", " ", text)
    return text[:_MAX_FIELD_CHARS].strip()


def _action_match(text: str) -> re.Match[str] | None:
    """The Next Action field: the first one after the first Condition field (a model that loops
    repeats fields; a chain of thought may say "next action" before the Condition), else the
    first one anywhere."""
    cond = _CONDITION_RE.search(text)
    if cond is not None:
        m = _ACTION_RE.search(text, cond.end())
        if m is not None:
            return m
    return _ACTION_RE.search(text)


def next_action_span(text: str) -> tuple[int, int] | None:
    """Character span [start, end) of the Next Action value in `text`, or None.

    The value runs to the end of its line (blank lines before it are skipped)."""
    if not isinstance(text, str):
        return None
    m = _action_match(text)
    if m is None:
        return None
    start = m.end()
    while start < len(text) and text[start] in " \t\r\n":
        start += 1
    end = text.find("\n", start)
    return start, (len(text) if end < 0 else end)


def parse_instruction(text: object) -> ParsedInstruction:
    """Parse `text` (any object; non-strings are unparsed).

    Returns:
        ParsedInstruction; chain_of_thought is everything before "Next Action:" (any reasoning
        plus the Condition line), the part the Reflector's LLM reads.
    """
    if not isinstance(text, str):
        return ParsedInstruction("", "", "", False, "" if text is None else repr(text)[:2000])
    raw = text
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    span = next_action_span(text)
    if span is None:
        return ParsedInstruction("", "", _clean(text), False, raw)
    action_match = _action_match(text)
    assert action_match is not None  # span found one
    next_action = _clean(text[span[0] : span[1]])
    head = text[: action_match.start()]
    cond_matches = list(_CONDITION_RE.finditer(head))
    condition = ""
    if cond_matches:
        condition = _clean(head[cond_matches[0].end() :])
    chain = head.strip()
    ok = bool(condition) and bool(next_action)
    return ParsedInstruction(condition, next_action, chain[:2000], ok, raw)
