"""Paired comparisons of experiment arms (issue 18, item 5).

Every arm of an experiment is rolled out on the same episode seeds (and, for fine-tuned arms,
once per training seed), so two arms' episodes pair up by (training seed, episode seed): the same
initial state, the same training seed. Pairing removes the between-episode variance that the
independent-proportions interval of :mod:`guides_pl.experiments.headline` pays for.

Per pair of arms A, B: the pairs both arms have (an arm rolled out once, like the base, pairs
under the first training seed only: repeating its episodes against every seed would count one
outcome several times), the discordant counts b (A won, B lost) and c, McNemar's exact p, a
bootstrap interval of p_A − p_B resampling episode seeds (each with its pairs of every training
seed), and the minimum detectable difference of a design of this many pairs at the observed
discordance rate (α 0.05, power 0.8).

Per-episode outcomes come from the results.json rows (`outcomes`, written by
:func:`guides_pl.experiments.experiment_report.build_report`) or, for an older results.json, from
the `rollouts.json` files beside it (`<arm>/seed_<s>/rollouts.json`, `<arm>/rollouts.json`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from guides_pl.stats import mcnemar_exact, mcnemar_mdd, paired_bootstrap

Outcomes = dict[tuple[int, int], bool]  # (training seed, episode seed) -> success


def outcomes_from_rollouts(rollouts: dict[str, Any]) -> dict[int, bool]:
    """{episode seed: success} of one `rollouts.json` dict (errored episodes count as failures,
    as in the table)."""
    return {int(e["seed"]): bool(e.get("success")) for e in rollouts.get("episodes") or []}


def stored_outcomes(stored: dict[str, dict[str, Any]]) -> Outcomes:
    """A results row's `outcomes` ({"seed": {"episode seed": success}}) keyed by whole numbers."""
    return {(int(s), int(e)): bool(v) for s, eps in stored.items() for e, v in eps.items()}


def arm_outcomes(report: dict[str, Any], arm: str) -> Outcomes | None:
    """Per-episode outcomes of one arm of an experiment report; None when none are recorded."""
    row = next((r for r in report.get("rows", []) if r.get("arm") == arm), None)
    if row is None:
        return None
    stored = row.get("outcomes")
    if stored:
        return stored_outcomes(stored)
    src = report.get("_path")
    if not src:
        return None
    root = Path(src).parent / arm
    out: Outcomes = {}
    for seed in row.get("seeds") or report.get("seeds") or [0]:
        path = root / f"seed_{seed}" / "rollouts.json"
        if not path.is_file() and seed == (row.get("seeds") or [seed])[0]:
            path = root / "rollouts.json"  # an arm rolled out once (the base)
        if path.is_file():
            try:
                data = json.loads(path.read_text())
            except json.JSONDecodeError as err:
                raise ValueError(f"{path}: not JSON ({err})") from err
            out.update({(int(seed), e): v for e, v in outcomes_from_rollouts(data).items()})
    return out or None


def compare(a: Outcomes, b: Outcomes, alpha: float = 0.05, power: float = 0.8, n_boot: int = 10_000,
            seed: int = 0) -> dict[str, Any]:
    """Paired statistics of arm A against arm B over their common (training seed, episode seed) keys."""
    keys = sorted(set(a) & set(b))
    n = len(keys)
    b_wins = sum(a[k] and not b[k] for k in keys)  # A succeeded, B failed
    c_wins = sum(b[k] and not a[k] for k in keys)
    clusters: dict[int, list[float]] = {}
    for k in keys:
        clusters.setdefault(k[1], []).append(float(a[k]) - float(b[k]))
    diff, lo, hi = paired_bootstrap(list(clusters.values()), n_boot=n_boot, seed=seed)
    disc = (b_wins + c_wins) / n if n else math.nan
    return {
        "pairs": n, "training_seeds": sorted({k[0] for k in keys}), "episode_seeds": len(clusters),
        "success_a": sum(a[k] for k in keys) / n if n else math.nan,
        "success_b": sum(b[k] for k in keys) / n if n else math.nan,
        "difference": diff, "bootstrap_ci95": [lo, hi], "a_only": b_wins, "b_only": c_wins,
        "discordance": disc, "mcnemar_p": mcnemar_exact(b_wins, c_wins) if n else math.nan,
        "mdd": mcnemar_mdd(n, disc, alpha, power) if n else math.nan,
        "mdd_connor": mcnemar_mdd(n, disc, alpha, power, method="connor") if n else math.nan,
        "alpha": alpha, "power": power,
    }


def default_pairs(arms: Sequence[str], control: str = "control", guides: str = "guides") -> list[tuple[str, str]]:
    """Every arm against control, and every other arm (not base) against GUIDES."""
    pairs = [(x, control) for x in arms if x != control] if control in arms else []
    if guides in arms:
        pairs += [(x, guides) for x in arms if x not in (control, guides, "base") and (x, guides) not in pairs]
    return pairs


def paired_comparisons(report: dict[str, Any], pairs: Sequence[tuple[str, str]] | None = None,
                       **kwargs: Any) -> dict[str, Any]:
    """{"comparisons": [...], "missing": [arms without per-episode outcomes]} for one report."""
    arms = [r["arm"] for r in report.get("rows", []) if r.get("episodes")]
    pairs = list(pairs) if pairs is not None else default_pairs(arms)
    cache: dict[str, Outcomes | None] = {}
    comps, missing = [], []
    for a, b in pairs:
        for x in (a, b):
            if x not in cache:
                cache[x] = arm_outcomes(report, x) if x in arms else None
        if cache[a] is None or cache[b] is None:
            missing += [x for x in (a, b) if cache[x] is None and x not in missing]
            continue
        comps.append({"a": a, "b": b, **compare(cache[a], cache[b], **kwargs)})
    return {"comparisons": comps, "missing": missing}


def _pts(x: float, sign: bool = True) -> str:
    return "n/a" if x is None or math.isnan(x) else (f"{100 * x:+.0f}" if sign else f"{100 * x:.0f}")


def format_paired(experiment: str, paired: dict[str, Any]) -> list[str]:
    """Markdown table rows (no header) for one experiment's comparisons."""
    lines = []
    for c in paired["comparisons"]:
        lo, hi = c["bootstrap_ci95"]
        p = c["mcnemar_p"]
        lines.append(
            f"| {experiment} | {c['a']} − {c['b']} | {c['pairs']} ({len(c['training_seeds'])}×{c['episode_seeds']}) | "
            f"{_pts(c['success_a'], False)}% vs {_pts(c['success_b'], False)}% | {_pts(c['difference'])} pts "
            f"[{_pts(lo)}, {_pts(hi)}] | {c['a_only']} / {c['b_only']} | "
            f"{'n/a' if math.isnan(p) else f'{p:.3f}'} | {_pts(c['mdd'], False)} pts |")
    return lines


PAIRED_HEADER = ["| experiment | A − B | pairs (seeds × episodes) | success A vs B | A − B, paired bootstrap 95% | "
                 "discordant A only / B only | McNemar exact p | MDD (α 0.05, power 0.8) |",
                 "|---|---|---|---|---|---|---|---|"]
