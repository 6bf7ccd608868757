"""A rollout policy's builder and options as a command takes them (`--entry`, `--options`), checked
before any worker starts: the builder is one of ours, every option one of its parameters, of its
annotated type (jsonargparse reads the signature), and `rewrite` rules compiled."""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from guides_pl.mapping_file import read_mapping

__all__ = ["check_entry", "check_options", "read_options"]


def read_options(spec: str | None) -> dict[str, Any]:
    """`--options`: None → {}; a .json/.yaml/.yml file (`guides_pl.mapping_file`); else inline
    JSON. Must be a mapping; errors name the option and the file."""
    if not spec:
        return {}
    if Path(spec).suffix.lower() in (".json", ".yaml", ".yml"):
        return read_mapping(spec, what="builder options", where=f"--options {spec}")
    try:
        value = json.loads(spec)
    except json.JSONDecodeError as err:
        raise ValueError(f"--options: neither a .json/.yaml file nor inline JSON ({err})") from err
    if not isinstance(value, dict):
        raise ValueError(f"--options {spec}: expected a mapping of builder options, got {type(value).__name__}")
    return value


def check_entry(entry: str) -> Callable[..., Any]:
    """`--entry`'s builder: an alias of `POLICY_ENTRIES` ("guided" and "reflective" as an experiment
    builds them, diagnostics included: `diagnostics.entries`) or a `guides_pl.*` "module:function"
    (never `os:system`: the command calls what it names). Raises ValueError naming the option."""
    from guides_pl.evaluation.specs import POLICY_ENTRIES, resolve_entry
    from guides_pl.experiments.diagnostics.entries import experiment_entry

    entry = experiment_entry(entry)
    target = POLICY_ENTRIES.get(entry, entry)
    if not target.startswith("guides_pl.") or ":" not in target:
        raise ValueError(f"--entry {entry!r}: not a policy builder; use one of {', '.join(POLICY_ENTRIES)} "
                         "or a guides_pl 'module:function'")
    builder = resolve_entry(entry)
    if not callable(builder):
        raise ValueError(f"--entry {entry!r}: {target} is not a function")
    return builder


def _guided_builder() -> Callable[..., Any]:
    from guides_pl.guidance.rollout_policy import from_spec

    return from_spec


def _names(fn: Callable[..., Any]) -> set[str]:
    return {n for n, p in inspect.signature(fn).parameters.items()
            if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)} - {"checkpoint"}


def check_options(entry: str, builder: Callable[..., Any], options: dict[str, Any], where: str = "--options") -> None:
    """Every key of `options` a parameter of `builder` (or, for a builder taking **options as the
    Reflector's does, of the guided one it passes them to), each value of its annotated type, and
    `rewrite` compiled. A bad option is one ValueError naming `where` and the key."""
    from jsonargparse import ArgumentParser

    takes_more = any(p.kind is p.VAR_KEYWORD for p in inspect.signature(builder).parameters.values())
    fns = [builder, _guided_builder()] if takes_more else [builder]
    known = set().union(*(_names(fn) for fn in fns))
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"{where}: {', '.join(map(repr, unknown))}: not an option of the {entry!r} builder "
                         f"(options: {', '.join(sorted(known))})")
    for fn in fns:
        mine = {k: v for k, v in options.items() if k in _names(fn)}
        if not mine:
            continue
        parser = ArgumentParser(exit_on_error=False)
        parser.add_function_arguments(fn, skip={"checkpoint"}, fail_untyped=False)
        try:
            parser.parse_object(mine, defaults=False)
        except Exception as err:  # jsonargparse's ArgumentError: the key and the type it expected
            raise ValueError(f"{where}: {' '.join(str(err).split())}") from err
    if options.get("rewrite"):
        from guides_pl.experiments.diagnostics.rewrite import compile_rules

        compile_rules(options["rewrite"], option=f"{where}: rewrite")
