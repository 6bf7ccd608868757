"""Instruction rewriting: an instruction source whose answers pass through regex substitutions.

An ablation tool for what an instruction's *text* carries beyond its phase. On StackNarrow the
tiny Instructor's approach answers drop the labeler's direction clause ("Approach the red cube
with the gripper open, and." where the training label says "..., moving forward and right.");
the arm below gives the expert oracle's answers the same form, so the oracle's phase timing
meets the Instructor's text::

    - {name: expert_oracle_nodir, train_from: guides,
       rollout: {source: expert_oracle, rewrite: [[', moving [a-z]+( and [a-z]+)*\\.$', ', and.']]}}

Substitutions are `re.sub(pattern, replacement, text)` applied in order, to every answer the
wrapped source gives (the gate still decides when it is asked). Patterns run on RE2 (google-re2,
linear time in the text: `(a+)+$` cannot backtrack), so look-arounds and back-references in a
pattern are refused; replacements use Python's template syntax (`\\1`, `\\g<name>`) and are checked
against the pattern's groups when the rules are compiled, and an answer longer than
`MAX_TEXT_CHARS` passes through unchanged (counted in `rewrite_skipped_queries`). Each episode's `guidance` stats
count the answers a rule changed (`rewritten_rate`). Agreement with the expert oracle is scored
on the phase verb (`guides_pl.guidance.oracle.instructions_agree`), so a rewrite that keeps the verb keeps it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from guides_pl.guidance.instructions import InstructionSource, WrappedSource

# An instruction is a sentence or two; an answer this long is not one (and is not matched).
MAX_TEXT_CHARS = 4096
_ESCAPES = {"a": "\a", "b": "\b", "f": "\f", "n": "\n", "r": "\r", "t": "\t", "v": "\v", "\\": "\\"}
_OCTAL = "01234567"


class RewriteRuleError(ValueError):
    """A `rewrite` rule that cannot run: the message names the rule and what is wrong."""


def _re2_compile(pattern: str, where: str) -> Any:
    import re2

    opts = re2.Options()
    opts.log_errors = False  # the error is raised, not also printed to stderr by the C++ library
    try:
        return re2.compile(pattern, opts)
    except re2.error as err:
        msg = err.args[0].decode(errors="replace") if err.args and isinstance(err.args[0], bytes) else str(err)
        raise RewriteRuleError(f"{where}: invalid regex {pattern!r} (not valid for RE2, the linear-time engine: "
                               f"no look-arounds or back-references): {msg}") from err


def _group(ref: str, compiled: Any, where: str, template: str) -> int:
    if ref.isdigit():
        index = int(ref)
        if index > compiled.groups:
            raise RewriteRuleError(f"{where}: replacement {template!r} refers to group {index}, but the pattern "
                                   f"has {compiled.groups} group(s)")
        return index
    if ref not in compiled.groupindex:
        known = ", ".join(sorted(compiled.groupindex)) or "none"
        raise RewriteRuleError(f"{where}: replacement {template!r} refers to group {ref!r}, which the pattern "
                               f"does not name (named groups: {known})")
    return int(compiled.groupindex[ref])


def parse_template(template: str, compiled: Any, where: str) -> list[str | int]:
    """A replacement in Python's `re.sub` syntax as literal strings and group numbers, every group
    checked against `compiled` (`.groups`, `.groupindex`). Raises RewriteRuleError naming `where`."""
    out: list[str | int] = []
    lit: list[str] = []
    i, n = 0, len(template)
    while i < n:
        c = template[i]
        if c != "\\":
            lit.append(c)
            i += 1
            continue
        if i + 1 >= n:
            raise RewriteRuleError(f"{where}: replacement {template!r} ends with a lone backslash")
        c = template[i + 1]
        ref = None
        if c == "g":
            end = template.find(">", i + 2)
            name = template[i + 3:end] if template.startswith("<", i + 2) and end > 0 else ""
            if not (name.isdigit() or name.isidentifier()):
                raise RewriteRuleError(f"{where}: replacement {template!r}: bad group reference at position {i} "
                                       "(\\g<name> or \\g<number>)")
            ref, i = name, end + 1
        elif c == "0":  # \\0 and up to two more octal digits: a character
            j = i + 2
            while j < min(n, i + 4) and template[j] in _OCTAL:
                j += 1
            lit.append(chr(int(template[i + 1:j], 8)))
            i = j
        elif c.isdigit():  # \\1-\\99 a group; three octal digits a character (as Python reads it)
            j = i + 2 + int(i + 2 < n and template[i + 2].isdigit())
            if j - i == 3 and c in _OCTAL and template[i + 2] in _OCTAL and j < n and template[j] in _OCTAL:
                code = int(template[i + 1:j + 1], 8)
                if code > 0o377:
                    raise RewriteRuleError(f"{where}: replacement {template!r}: octal escape out of range at {i}")
                lit.append(chr(code))
                i = j + 1
            else:
                ref, i = template[i + 1:j], j
        elif c in _ESCAPES:
            lit.append(_ESCAPES[c])
            i += 2
        elif c.isascii() and c.isalpha():
            raise RewriteRuleError(f"{where}: replacement {template!r}: bad escape \\{c} at position {i}")
        else:  # Python keeps the backslash of any other escape ("\\." is a backslash and a dot)
            lit.append("\\" + c)
            i += 2
        if ref is not None:
            if lit:
                out.append("".join(lit))
                lit = []
            out.append(_group(ref, compiled, where, template))
    if lit:
        out.append("".join(lit))
    return out


def compile_rules(rules: Sequence[Sequence[str]] | Mapping[str, str], option: str = "rewrite") -> list[tuple[Any, list[str | int]]]:
    """`[[pattern, replacement], ...]` (or {pattern: replacement}) as compiled RE2 rules with parsed
    replacements, in order.

    Raises RewriteRuleError (a ValueError) naming `option` and the rule for a malformed entry, a
    pattern RE2 refuses, or a replacement referring to a group the pattern does not have."""
    if not isinstance(rules, (Mapping, list, tuple)):
        raise RewriteRuleError(f"{option}: expected a list of [pattern, replacement] pairs, got {type(rules).__name__}")
    items = list(rules.items()) if isinstance(rules, Mapping) else list(rules)
    out: list[tuple[Any, list[str | int]]] = []
    for i, rule in enumerate(items):
        where = f"{option} rule {i}"
        if (isinstance(rule, (str, bytes)) or not isinstance(rule, (list, tuple)) or len(rule) != 2
                or not all(isinstance(x, str) for x in rule)):
            raise RewriteRuleError(f"{where}: expected [pattern, replacement] (two strings), got {rule!r}")
        compiled = _re2_compile(rule[0], where)
        out.append((compiled, parse_template(rule[1], compiled, where)))
    if not out:
        raise RewriteRuleError(f"{option}: no rules given")
    return out


def _expand(pieces: list[str | int], match: Any) -> str:
    return "".join(p if isinstance(p, str) else (match.group(p) or "") for p in pieces)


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
        self.skipped = 0

    def rewrite(self, text: str) -> str:
        """`text` with every rule applied; unchanged when longer than MAX_TEXT_CHARS."""
        if len(text) > MAX_TEXT_CHARS:
            return text
        for pattern, pieces in self.rules:
            text = pattern.sub(lambda m, pieces=pieces: _expand(pieces, m), text)
        return text

    def reset(self) -> None:
        super().reset()
        self.rewritten = 0
        self.skipped = 0

    def _answer(self, text: str, task: str) -> str:
        self.skipped += int(len(text) > MAX_TEXT_CHARS)
        out = self.rewrite(text)
        self.rewritten += int(out != text)
        return out

    def _own_stats(self) -> dict[str, float]:
        stats = {"rewritten_queries": float(self.rewritten),
                 "rewritten_rate": self.rewritten / self.queries if self.queries else 0.0}
        if self.skipped:
            stats["rewrite_skipped_queries"] = float(self.skipped)
        return stats


def rewrite_source(source: InstructionSource | None,
                   rules: Sequence[Sequence[str]] | Mapping[str, str] | None) -> InstructionSource | None:
    """`source` wrapped when rules are given (the `rewrite` diagnostic, `diagnostics.builder`)."""
    if source is None or not rules:
        return source
    return RewrittenSource(source, rules)
