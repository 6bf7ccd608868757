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
* every arm they share has the same outcomes where both have them (a stage re-run from the same
  inputs); where one file has the arm with more training seeds (a superset), the fuller row is
  kept. An arm rolled out once (the base) is compared by episode seed, whichever training seed
  its run filed it under.
* an arm the files have on **disjoint training seeds** (seed 2 added to a table of seeds 0–1) is
  one row of the union, when the two rows are the same arm (kind, guidance, rollout, epochs, …):
  its success, interval and per-seed rates recomputed from the pooled per-episode outcomes, its
  cost summed, its means over seeds weighted by seeds. What each run pooled over its own recorded
  steps (on-policy agreement, leverage) cannot be pooled exactly from two different figures: the
  row gives None there (the figure itself where both are equal) and lists each run's under `parts`.

Files of different experiments stay separate rows. A file that shares a name with another but
fails a check is a ValueError naming both files and the field: never a silent merge. Rows keep
what their own run measured (cost, agreement, leverage); the combined report lists its files.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from guides_pl.experiments.paired import Outcomes, stored_outcomes
from guides_pl.stats import wilson_interval

#: the report fields that must be equal for two files to be one experiment
IDENTITY = ("config", "base_ckpt")
#: the rollout fields that name the test episodes
EPISODE_KEYS = ("n_episodes", "horizon", "seed")
#: what makes two rows one arm, so that their training seeds can be pooled
ARM_IDENTITY = ("kind", "guidance", "train_from", "rollout", "epochs", "schedule_rule", "eta_params", "theta_params")
#: a row's means over its training seeds: pooled exactly, weighted by each part's seeds
SEED_MEANS = ("query_rate", "instructor_ms_per_step", "train_time_s")
#: what a run pooled over its own recorded steps (or measured on its first seed): listed per part
PER_PART = ("instruction_agreement", "instruction_agreement_exact", "leverage", "reflector")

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


def _rate(eps: dict[str, Any]) -> float:
    return sum(bool(v) for v in eps.values()) / len(eps)


def _weighted(a: Any, b: Any, wa: int, wb: int) -> Any:
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (a, b)):
        return None
    return (wa * a + wb * b) / (wa + wb)


def _part(report: dict[str, Any], row: dict[str, Any]) -> list[dict[str, Any]]:
    return row.get("parts") or [{"source": _where(report), "seeds": row.get("seeds"), **{k: row.get(k) for k in PER_PART}}]


def _pool_seeds(into: dict[str, Any], mine: dict[str, Any], rep: dict[str, Any], row: dict[str, Any]) -> dict[str, Any]:
    """One row from two runs of one arm on disjoint training seeds (see the module docstring)."""
    for key in ARM_IDENTITY:
        if mine.get(key) != row.get(key):
            raise ValueError(f"{_where(rep)}: arm {row['arm']!r} has {key} {row.get(key)!r} where {into['_paths'][0]} "
                             f"has {mine.get(key)!r}: not the same arm, so its training seeds cannot be pooled")
    outcomes = {**mine["outcomes"], **row["outcomes"]}  # {"training seed": {"episode seed": success}}
    seeds = sorted(int(s) for s in outcomes)
    n = sum(len(eps) for eps in outcomes.values())
    succ = sum(bool(v) for eps in outcomes.values() for v in eps.values())
    wa, wb = len(mine["outcomes"]), len(row["outcomes"])
    ga, gb = mine.get("guidance_stats") or {}, row.get("guidance_stats") or {}
    ca, cb = mine.get("cost") or {}, row.get("cost") or {}
    return {**mine, "episodes": n, "errors": int(mine.get("errors") or 0) + int(row.get("errors") or 0),
            "successes": succ, "success_rate": succ / n, "success_ci95": list(wilson_interval(succ, n)),
            "success_per_seed": [_rate(outcomes[str(s)]) for s in seeds], "seeds": seeds, "outcomes": outcomes,
            **{k: _weighted(mine.get(k), row.get(k), wa, wb) for k in SEED_MEANS},
            "guidance_stats": {k: _weighted(ga[k], gb[k], wa, wb) for k in ga if k in gb},
            "cost": {k: ca[k] + cb[k] for k in ca if k in cb},
            # two equal figures pool to that figure (a fresh oracle agrees with itself on every step)
            **{k: mine.get(k) if mine.get(k) == row.get(k) else None for k in PER_PART},
            "parts": _part(into, mine) + _part(rep, row)}


def _merge_into(into: dict[str, Any], rep: dict[str, Any]) -> None:
    _check_same_experiment(into, rep)
    if len(into["_paths"]) == 1:  # its first merge: every row of a combined report carries its outcomes
        for row in into["rows"]:
            row_outcomes(into, row)
    theirs_by_arm = {row.get("arm"): row_outcomes(rep, row) for row in rep["rows"]}  # read (and checked) once
    have = {r["arm"]: r for r in into["rows"]}
    shared = [r for r in rep["rows"] if r.get("arm") in have]
    if not shared:
        raise ValueError(f"{_where(rep)} and {into['_paths'][0]}: experiment {rep.get('name')!r} in both, but no arm in "
                         "common, so nothing shows they roll out the same policy on the same episodes; re-run one arm "
                         "of the table beside the new ones (the base: one rollout) and combine again")
    bridged = False
    for row in shared:
        kept = have[row["arm"]]
        mine, theirs = row_outcomes(into, kept), theirs_by_arm[row["arm"]]
        once = kept.get("kind") == "base" and row.get("kind") == "base"
        if once:  # rolled out once: filed under its run's first training seed, compared by episode
            mine, theirs = ({e: v for (_, e), v in o.items()} for o in (mine, theirs))
        common = set(mine) & set(theirs)
        diff = sorted(k for k in common if mine[k] != theirs[k])
        if diff:
            shown = _describe(diff) if not once else ", ".join(f"episode {e}" for e in diff[:3])
            raise ValueError(f"{_where(rep)}: arm {row['arm']!r} differs from {into['_paths'][0]}'s on "
                             f"{len(diff)} episode(s) ({shown}): not the same stage, so not one experiment")
        bridged = bridged or bool(common)
        if once or set(theirs) <= set(mine):
            continue
        if set(mine) < set(theirs):  # the same stage with more training seeds: keep the fuller row
            into["rows"][into["rows"].index(kept)] = row
        elif common:
            raise ValueError(f"{_where(rep)}: arm {row['arm']!r} has training seeds {row.get('seeds')} where "
                             f"{into['_paths'][0]} has {kept.get('seeds')}: they overlap in part, so pooling them "
                             "would count the shared seeds twice; combine files whose seeds are disjoint or nested")
        else:  # disjoint training seeds: one row of the union
            into["rows"][into["rows"].index(kept)] = _pool_seeds(into, kept, rep, row)
    if not bridged:
        raise ValueError(f"{_where(rep)} and {into['_paths'][0]}: no arm has episodes in common (every shared arm ran "
                         "on other training seeds), so nothing shows they roll out the same policy on the same "
                         "episodes; re-run one arm of the table beside the new ones (the base: one rollout)")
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
