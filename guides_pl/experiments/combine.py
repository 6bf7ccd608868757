"""One experiment's arms from several `guides-pl experiment` runs, put together for analysis.

The arms of one table need not run in one invocation or one folder: a later session adds
`control_more_data` to a table whose `control` ran days before, on a machine whose stage cache
is gone. `guides-pl analyze headline a.json b.json` (and `analyze sweep`) combine results files
of one experiment, and only when the files show that they are one:

* the same experiment name, config file and base checkpoint (its sha256 where both files record
  it, else its path), and the same test episodes (rollout `n_episodes`, `horizon`, `seed`);
* at least one arm in common, the **bridge**, with the same outcome on every (training seed,
  episode seed): the same policy rolled out on the same episodes by the same code and data
  (re-running the `base` arm beside the new arms costs one rollout of the base checkpoint);
* every arm they share has the same outcomes (a stage re-run from the same inputs); where one
  file has the arm with more training seeds (a superset), the fuller row is kept.

Files of different experiments stay separate rows. A file that shares a name with another but
fails a check is a ValueError naming both files and the field: never a silent merge. Rows keep
what their own run measured (cost, agreement, leverage); the combined report lists its files.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from guides_pl.experiments.paired import Outcomes, stored_outcomes

#: the report fields that must be equal for two files to be one experiment
IDENTITY = ("config", "base_ckpt")
#: the rollout fields that name the test episodes
EPISODE_KEYS = ("n_episodes", "horizon", "seed")

def _where(report: dict[str, Any]) -> str:
    return str(report.get("_path", "<results>"))


def row_outcomes(report: dict[str, Any], row: dict[str, Any]) -> Outcomes:
    """{(training seed, episode seed): success} of a row, from its stored `outcomes`."""
    stored = row.get("outcomes")
    if not isinstance(stored, dict) or not stored:
        raise ValueError(f"{_where(report)}: arm {row.get('arm')!r} has no per-episode 'outcomes'; combining "
                         "results files needs them (re-run the arm, or analyze the file alone)")
    return stored_outcomes(stored)


def _check_same_experiment(into: dict[str, Any], rep: dict[str, Any]) -> None:
    first = into["_paths"][0]
    keys = list(IDENTITY)
    if into.get("base_ckpt_sha256") and rep.get("base_ckpt_sha256"):  # the bytes, where both recorded them
        keys[keys.index("base_ckpt")] = "base_ckpt_sha256"
    for key in keys:
        if into.get(key) != rep.get(key):
            raise ValueError(f"{_where(rep)}: field {key!r} is {rep.get(key)!r} where {first} (the same experiment "
                             f"name {rep.get('name')!r}) has {into.get(key)!r}: not one experiment; analyze them apart")
    a, b = into.get("rollout") or {}, rep.get("rollout") or {}
    for key in EPISODE_KEYS:
        if a.get(key) != b.get(key):
            raise ValueError(f"{_where(rep)}: field 'rollout.{key}' is {b.get(key)!r} where {first} has "
                             f"{a.get(key)!r}: other test episodes, so its arms cannot be paired with that file's")


def _describe(diff: Sequence[tuple[int, int]]) -> str:
    shown = ", ".join(f"seed {s} episode {e}" for s, e in list(diff)[:3])
    return shown + (f" and {len(diff) - 3} more" if len(diff) > 3 else "")


def _merge_into(into: dict[str, Any], rep: dict[str, Any]) -> None:
    _check_same_experiment(into, rep)
    if len(into["_paths"]) == 1:  # its first merge: every row of a combined report carries its outcomes
        for row in into["rows"]:
            row_outcomes(into, row)
    for row in rep["rows"]:
        row_outcomes(rep, row)
    have = {r["arm"]: r for r in into["rows"]}
    shared = [r for r in rep["rows"] if r.get("arm") in have]
    if not shared:
        raise ValueError(f"{_where(rep)} and {into['_paths'][0]}: experiment {rep.get('name')!r} in both, but no arm in "
                         "common, so nothing shows they roll out the same policy on the same episodes; re-run one arm "
                         "of the table beside the new ones (the base: one rollout) and combine again")
    for row in shared:
        mine, theirs = row_outcomes(into, have[row["arm"]]), row_outcomes(rep, row)
        common = set(mine) & set(theirs)
        diff = sorted(k for k in common if mine[k] != theirs[k])
        if diff or not common:
            raise ValueError(f"{_where(rep)}: arm {row['arm']!r} differs from {into['_paths'][0]}'s on "
                             f"{len(diff) or 'all'} episode(s){f' ({_describe(diff)})' if diff else ''}: "
                             "not the same stage, so not one experiment")
        if not (set(mine) <= set(theirs) or set(theirs) <= set(mine)):
            raise ValueError(f"{_where(rep)}: arm {row['arm']!r} has training seeds {row.get('seeds')} where "
                             f"{into['_paths'][0]} has {have[row['arm']].get('seeds')}: a row's figures cannot be "
                             "merged across seeds; re-run the arm with all its seeds in one folder")
        if len(theirs) > len(mine):  # the same stage with more training seeds: keep the fuller row
            into["rows"][into["rows"].index(have[row["arm"]])] = row
    into["rows"].extend(row for row in rep["rows"] if row.get("arm") not in have)
    into["seeds"] = sorted({*(into.get("seeds") or []), *(rep.get("seeds") or [])})
    into["_paths"].append(_where(rep))
    into["_path"] = " + ".join(into["_paths"])


def combine_reports(reports: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Reports (as `inputs.load_results` gives them) with those of one experiment name combined.

    Order is kept: an experiment's row sits where its first file was; rows of a later file that
    the first lacks are appended. Raises ValueError where files of one name are not one
    experiment (see the module docstring)."""
    out: list[dict[str, Any]] = []
    for rep in reports:
        same = next((r for r in out if r.get("name") == rep.get("name")), None)
        if same is None:  # a new rows list: merging never alters the caller's reports or their rows
            out.append({**rep, "rows": list(rep["rows"]), "_paths": [_where(rep)]})
        else:
            _merge_into(same, rep)
    return out


def combine_one(reports: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The one experiment `reports` are (combined); a ValueError if they name several."""
    combined = combine_reports(reports)
    if len(combined) != 1:
        names = ", ".join(repr(r.get("name")) for r in combined)
        raise ValueError(f"expected the results files of one experiment; they name {len(combined)}: {names}")
    return combined[0]
