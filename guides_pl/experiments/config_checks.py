"""The checks of an experiment config that types alone do not make, and one-line messages
from jsonargparse's nested errors (`guides_pl.experiments.experiment_config` parses).

Every field that names code is resolved through an allow-list before anything is imported
(`check_code_paths`: `class_path` values; `resolve_evaluator`: the rollout runner); jsonargparse
then checks the class is of the field's type (a `LightningDataModule` for `data`, ...), as
`fit` does. Folder names (`name`, arm names) cannot leave `output_dir` (`safe_name`).
"""

from __future__ import annotations

import re
import types
from collections.abc import Callable, Sequence
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, Union, get_args, get_origin, get_type_hints

DEFAULT_EVALUATOR = "guides_pl.evaluation.rollout:run_rollouts"
#: module prefixes a `class_path` / `evaluator` may name; nothing else is imported
ALLOWED_CODE_PREFIXES = ("guides_pl.", "lightning.pytorch.", "lightning.fabric.", "torch.optim.")
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


class ExperimentConfigError(ValueError):
    """A bad experiment config: one line naming the file and the field."""

    def __init__(self, path: str | Path, message: str) -> None:
        message = _printable(message)  # one line whatever the config's keys and values hold
        super().__init__(f"{_printable(str(path))}: {message}")
        self.where, self.message = path, message


def _printable(text: str) -> str:
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)



_SCHEMA_NAMES = ("FinetuneConfig", "AEMConfig", "RolloutConfig", "ExperimentRolloutConfig", "GuidedRolloutConfig",
                 "OracleOptions", "InstructorOptions", "ArmFields")
_NOISE = re.compile(r"Does not validate against|Subtypes:|^\s*Errors:|Given value type|NoneType")


def explain(text: str, given: Sequence[tuple[str | Path, dict[str, Any]]] = (),
            parse_arm: Callable[[Any], Any] | None = None) -> tuple[str, str]:
    """(full dotted field, what is wrong) from a jsonargparse error message."""
    if parse_arm is not None and re.match(r'Parser key "arms":\s*\n\s*Problem with given class_path', text):
        arms = next((raw["arms"] for _, raw in reversed(list(given)) if isinstance(raw.get("arms"), list)), None)
        for i, arm in enumerate(arms or []):
            try:
                parse_arm(arm)
            except Exception as inner:  # noqa: BLE001 - explained as the arm's one line
                dotted, reason = explain(str(inner))
                label = f" (arm {arm['name']!r})" if isinstance(arm, dict) and isinstance(arm.get("name"), str) else ""
                return (f"arms[{i}].{dotted}" if dotted != "config" else f"arms[{i}]"), reason + label
    keys: list[str] = []
    reason = ""
    for line in text.splitlines():
        if _NOISE.search(line):
            continue
        if m := re.search(r'Parser key "([^"]+)"', line):
            keys.append(m.group(1))
            rest = line[m.end():].strip(" :")
            reason = rest or reason
        elif m := re.search(r"Problem with given class_path '([\w.]+)'", line):
            if not m.group(1).endswith(_SCHEMA_NAMES):
                keys.append("init_args")
        elif m := re.search(r"Group '([^']+)' does not accept option '([^']+)'", line):
            return f"{m.group(1)}.{m.group(2)}", "unknown field"
        elif m := re.search(r"(?:Option|Key) '([^']+)' is not (?:accepted|expected)", line):
            return ".".join([*keys, m.group(1)]), "unknown field"
        elif m := re.search(r"unrecognized arguments: (\S+)", line):
            return m.group(1).lstrip("-"), "unknown field"
        elif line.strip().startswith("Given value:"):
            if "Got value" not in reason:
                reason = f"{reason} (got {line.split(':', 1)[1].strip()})" if reason else line.strip()
        elif line.strip():
            reason = line.strip().lstrip("- ")
    return (".".join(keys) or "config"), (reason or " ".join(text.split()))


def who_sets(dotted: str, given: Sequence[tuple[str | Path, Any]], overrides: Sequence[str] = ()) -> str | Path | None:
    """Where `dotted` was set: the command line when a dotted option there sets it (or a part of
    it), else the last source whose mapping sets its top-level section."""
    for flag in overrides:
        key = flag[2:].split("=", 1)[0] if flag.startswith("--") else None
        if key and (dotted == key or dotted.startswith(key + ".") or key.startswith(dotted + ".")):
            return "command line"
    top = re.split(r"[.\[=]", dotted, maxsplit=1)[0]
    for where, raw in reversed(list(given)):
        if isinstance(raw, dict) and top in raw:
            return where
    return None


def check_shapes(raw: Any, schema: type, where: str | Path, at: str) -> None:
    """A section the schema types as a group (a dataclass) must be a mapping: jsonargparse, told
    to fill in no defaults, lets `finetune: [1, 2]` through."""
    if not isinstance(raw, dict):
        return
    hints = get_type_hints(schema)
    for f in fields(schema):
        if f.name in raw and raw[f.name] is None and dataclass_in(hints[f.name]) is not None:
            del raw[f.name]  # an empty section (`finetune:`) sets nothing
        if f.name not in raw or raw[f.name] is None:
            continue
        group = dataclass_in(hints[f.name])
        value, dotted = raw[f.name], f"{at}{f.name}"
        if group is not None:
            if not isinstance(value, dict):
                raise ExperimentConfigError(where, f"{dotted}: expected a mapping of {group.__name__} fields, got {value!r}")
            check_shapes(value, group, where, dotted + ".")
        elif get_origin(hints[f.name]) is list and isinstance(value, list):
            item = dataclass_in(get_args(hints[f.name])[0])
            for i, v in enumerate(value):
                if item is not None and not isinstance(v, dict):
                    raise ExperimentConfigError(where, f"{dotted}[{i}]: expected a mapping of {item.__name__} fields, got {v!r}")
                if item is not None:
                    check_shapes(v, item, where, f"{dotted}[{i}].")
    for key in ("data", "trainer"):
        if not at and key in raw and raw[key] is not None and not isinstance(raw[key], dict):
            raise ExperimentConfigError(where, f"{key}: expected a mapping, got {raw[key]!r}")


def dataclass_in(tp: Any) -> type | None:
    if is_dataclass(tp):
        return tp
    if get_origin(tp) in (Union, types.UnionType):
        found = [a for a in get_args(tp) if is_dataclass(a)]
        return found[0] if found else None
    return None


def known_fields(dotted: str, schema: type) -> list[str] | None:
    """The field names of the group `dotted`'s last part lies in (None: not a schema group)."""
    parts = [p for p in re.split(r"\.|\[\d+\]", dotted) if p]
    for part in parts[:-1]:
        hints = get_type_hints(schema)
        if part not in hints:
            return None
        tp = hints[part]
        group = dataclass_in(tp) or (dataclass_in(get_args(tp)[0]) if get_origin(tp) is list else None)
        if group is None:
            return None
        schema = group
    return [f.name for f in fields(schema)]


def check_code_paths(raw: Any, where: str | Path, at: str = "") -> None:
    """Every `class_path` in the config (and `evaluator`) names a module of the allow-list, before
    anything is imported; jsonargparse then checks the class is of the field's type."""
    if isinstance(raw, dict):
        for k, v in raw.items():
            dotted = f"{at}.{k}" if at else str(k)
            if not isinstance(k, str) or not k.strip() or "." in k:
                raise ExperimentConfigError(where, f"{at or 'config'}: {k!r} is not a field name "
                                                   "(names are non-empty strings without dots)")
            if k == "class_path" and not (isinstance(v, str) and v.startswith(ALLOWED_CODE_PREFIXES)):
                raise ExperimentConfigError(where, f"{dotted}: {v!r} is not a class of {', '.join(ALLOWED_CODE_PREFIXES)} "
                                                   "(a config names code only from the project and Lightning)")
            check_code_paths(v, where, dotted)
    elif isinstance(raw, list):
        for i, v in enumerate(raw):
            check_code_paths(v, where, f"{at}[{i}]")


def resolve_evaluator(target: str, where: str | Path = "config") -> Any:
    """The rollout runner `module:function` names: a function of the project whose signature takes
    (spec, env_args, rollout_config, task=...) — never any other callable."""
    import importlib
    import inspect

    module_name, _, func = str(target).partition(":")
    if not module_name.startswith("guides_pl.") or not func.isidentifier():
        raise ExperimentConfigError(where, f"evaluator: {target!r} must be 'guides_pl.<module>:<function>' "
                                           f"(default {DEFAULT_EVALUATOR})")
    try:
        obj = getattr(importlib.import_module(module_name), func)
    except (ImportError, AttributeError) as err:
        raise ExperimentConfigError(where, f"evaluator: cannot resolve {target!r}: {err}") from err
    try:
        if not inspect.isfunction(obj):
            raise TypeError("not a function")
        inspect.signature(obj).bind(None, {}, None, task="")
    except TypeError as err:
        raise ExperimentConfigError(where, f"evaluator: {target!r} is not a rollout runner "
                                           f"(spec, env_args, config, task=...): {err}") from err
    return obj


def safe_name(value: str, where: str | Path, dotted: str) -> str:
    """A folder name under `output_dir` (experiment and arm names): no separators, no `..`."""
    if not isinstance(value, str) or not _SAFE_NAME.match(value) or ".." in value:
        raise ExperimentConfigError(where, f"{dotted}: {value!r} must be a plain folder name "
                                           "(letters, digits, _ . -; no '/' or '..'): it names a folder under output_dir")
    return value


