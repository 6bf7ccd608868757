"""Reading the JSON files the analyses take (results.json, rollouts.json): one error per bad file.

A hand-edited file (a row that is not a mapping, a missing key, a null interval, a string for a
number) is refused before any analysis runs, by one ValueError naming the file and the field
(`runs/x/results.json: field 'rows[2].success_ci95': expected [low, high] numbers, got None`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def read_json(path: str | Path, what: str) -> Any:
    """The parsed JSON of `path`; a missing or malformed file is a ValueError naming it
    ("<path>: no such <what> file" / "<path>: not JSON (...)")."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as err:
        raise ValueError(f"{path}: no such {what} file") from err
    except IsADirectoryError as err:
        raise ValueError(f"{path}: a folder, not a {what} file") from err
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not JSON (not UTF-8 text)") from err
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not JSON ({err})") from err


def _bad(path: Path, field: str, expected: str, value: Any) -> ValueError:
    shown = repr(value)
    return ValueError(f"{path}: field '{field}': expected {expected}, got {shown if len(shown) < 60 else shown[:57] + '...'}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check_int_keys(path: Path, field: str, value: Any) -> None:
    """{"<int>": ...} mappings (outcomes by training seed, then by episode seed)."""
    if not isinstance(value, dict):
        raise _bad(path, field, "a mapping", value)
    for k in value:
        try:
            int(k)
        except (TypeError, ValueError):
            raise _bad(path, f"{field}.{k}", "an integer seed as key", k) from None


def check_results_row(path: Path, i: int, row: Any) -> None:
    """One `rows[i]` of a results.json, as the headline, sweep and paired analyses read it."""
    where = f"rows[{i}]"
    if not isinstance(row, dict):
        raise _bad(path, where, "a mapping (one arm)", row)
    if not isinstance(row.get("arm"), str):
        raise _bad(path, f"{where}.arm", "the arm's name (a string)", row.get("arm"))
    if not row.get("episodes"):  # an arm not rolled out: listed, never read further
        if "episodes" in row and not (_is_int(row["episodes"]) and row["episodes"] == 0) and row["episodes"] is not None:
            raise _bad(path, f"{where}.episodes", "a whole number >= 0", row["episodes"])
        return
    n = row["episodes"]
    if not _is_int(n) or n < 0:
        raise _bad(path, f"{where}.episodes", "a whole number >= 0", n)
    s = row.get("successes")
    if not _is_int(s) or not 0 <= s <= n:
        raise _bad(path, f"{where}.successes", f"a whole number in [0, episodes={n}]", s)
    rate = row.get("success_rate")
    if not _is_number(rate) or not 0 <= rate <= 1:
        raise _bad(path, f"{where}.success_rate", "a number in [0, 1]", rate)
    ci = row.get("success_ci95")
    if not (isinstance(ci, list) and len(ci) == 2 and all(_is_number(x) for x in ci) and ci[0] <= ci[1]):
        raise _bad(path, f"{where}.success_ci95", "[low, high] numbers", ci)
    for key, ok, expected in (("epochs", lambda v: v is None or _is_number(v), "a number or null"),
                              ("rollout", lambda v: v is None or isinstance(v, dict), "a mapping or null"),
                              ("guidance_stats", lambda v: v is None or isinstance(v, dict), "a mapping or null"),
                              ("seeds", lambda v: v is None or (isinstance(v, list) and all(map(_is_int, v))),
                               "a list of whole numbers or null")):
        if key in row and not ok(row[key]):
            raise _bad(path, f"{where}.{key}", expected, row[key])
    ro = row.get("rollout") or {}
    if ro.get("corrupt_p") is not None and not (_is_number(ro["corrupt_p"]) and 0 <= ro["corrupt_p"] <= 1):
        raise _bad(path, f"{where}.rollout.corrupt_p", "a number in [0, 1]", ro["corrupt_p"])
    measured = (row.get("guidance_stats") or {}).get("corrupt_rate")
    if measured is not None and not _is_number(measured):
        raise _bad(path, f"{where}.guidance_stats.corrupt_rate", "a number or null", measured)
    if row.get("outcomes"):
        _check_int_keys(path, f"{where}.outcomes", row["outcomes"])
        for seed, eps in row["outcomes"].items():
            _check_int_keys(path, f"{where}.outcomes.{seed}", eps)
            for e, v in eps.items():
                # the experiment report writes 0 / 1 (experiment_report.build_report); true / false read the same
                if not (isinstance(v, bool) or (isinstance(v, int) and v in (0, 1))):
                    raise _bad(path, f"{where}.outcomes.{seed}.{e}", "0 / 1 (or true / false)", v)


def _beside_rollouts(path: Path, report: dict[str, Any], row: dict[str, Any]) -> list[Path]:
    """The rollouts.json files the paired analysis reads for `row` (as `paired.arm_outcomes` finds them)."""
    root = path.parent / row["arm"]
    seeds = row.get("seeds") or report.get("seeds") or [0]
    found = []
    for seed in seeds:
        p = root / f"seed_{seed}" / "rollouts.json"
        if not p.is_file() and seed == seeds[0]:
            p = root / "rollouts.json"
        if p.is_file():
            found.append(p)
    return found


def check_rollouts(path: Path, data: Any, steps: bool = False) -> list[dict[str, Any]]:
    """A rollouts.json's `episodes` (each a mapping with a whole-number `seed`; with `steps`, the
    per-step `instruction` and `oracle` lists of equal length)."""
    if not isinstance(data, dict):
        raise _bad(path, "(top level)", "a mapping with 'episodes'", type(data).__name__)
    eps = data.get("episodes")
    if eps is None:
        eps = []
    if not isinstance(eps, list):
        raise _bad(path, "episodes", "a list", eps)
    for i, e in enumerate(eps):
        if not isinstance(e, dict):
            raise _bad(path, f"episodes[{i}]", "a mapping (one episode)", e)
        if "seed" in e and not _is_int(e["seed"]) or "seed" not in e and not steps:
            raise _bad(path, f"episodes[{i}].seed", "a whole number", e.get("seed"))
        if "success" in e and not isinstance(e["success"], (bool, type(None))):
            raise _bad(path, f"episodes[{i}].success", "true or false", e["success"])
        if steps and "steps" in e and e["steps"] is not None:
            s = e["steps"]
            if not isinstance(s, dict):
                raise _bad(path, f"episodes[{i}].steps", "a mapping of per-step lists", s)
            lists = {}
            for key in ("instruction", "oracle"):
                v = s.get(key, [])
                if not isinstance(v, list) or not all(x is None or isinstance(x, str) for x in v):
                    raise _bad(path, f"episodes[{i}].steps.{key}", "a list of strings", v)
                lists[key] = v
            if len(lists["instruction"]) != len(lists["oracle"]):
                raise ValueError(f"{path}: field 'episodes[{i}].steps': {len(lists['instruction'])} instructions "
                                 f"but {len(lists['oracle'])} oracle labels (one of each per recorded step)")
    return eps


def load_results(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """Experiment `results.json` files, every field the analyses read checked (and the
    rollouts.json files beside them the paired comparisons read); each gets `_path`."""
    out = []
    for p in paths:
        path = Path(p)
        report = read_json(path, "results")
        if not isinstance(report, dict):
            raise _bad(path, "(top level)", "a mapping (an experiment results.json)", type(report).__name__)
        rows = report.get("rows")
        if not isinstance(rows, list):
            raise ValueError(f"{path}: field 'rows' missing or not a list; expected an experiment results.json")
        for key, ok, expected in (("name", lambda v: v is None or isinstance(v, (str, int, float)), "a string"),
                                  ("seeds", lambda v: v is None or (isinstance(v, list) and all(map(_is_int, v))),
                                   "a list of whole numbers")):
            if key in report and not ok(report[key]):
                raise _bad(path, key, expected, report[key])
        for i, row in enumerate(rows):
            check_results_row(path, i, row)
            if row.get("episodes") and not row.get("outcomes"):
                for beside in _beside_rollouts(path, report, row):
                    check_rollouts(beside, read_json(beside, "rollouts"))
        report["_path"] = str(path)
        out.append(report)
    return out


def load_rollouts_with_steps(paths: Sequence[str | Path]) -> list[tuple[Path, list[dict[str, Any]]]]:
    """(path, episodes) of rollouts.json files, the per-step records checked."""
    return [(Path(p), check_rollouts(Path(p), read_json(p, "rollouts"), steps=True)) for p in paths]
