"""The headline table across experiments (issue 10): GUIDES vs control per task, and the mean gain.

Input: the `results.json` of several `guides-pl experiment` runs (one per task or architecture).
Per experiment: base, control, GUIDES and (when the experiment has it) the Reflector arm, each
pooled over training seeds with its Wilson 95% interval; GUIDES − control with a 95% interval
(normal approximation for two independent proportions, as the seed reports its gains); then the
mean absolute gain (points) and the mean relative gain (GUIDES / control − 1) over experiments.
An experiment without a control or GUIDES arm is listed but left out of the means.

Because all arms share episode seeds, each experiment also gets paired comparisons
(:mod:`guides_pl.experiments.paired`: McNemar's exact test, a paired bootstrap over episode seeds
and the design's minimum detectable difference), printed beside the table.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from guides_pl.atomic import atomic_write_bytes
from guides_pl.experiments.experiment_report import _clean, save_figure
from guides_pl.experiments.paired import (
    PAIRED_HEADER,
    arm_outcomes,
    compare,
    format_paired,
    paired_comparisons,
)
from guides_pl.stats import Z_95, across_seeds_test, holm_adjust


def difference_interval(s1: int, n1: int, s2: int, n2: int, z: float = Z_95) -> tuple[float, float, float]:
    """p1 − p2 and its normal-approximation 95% interval (nan for an empty arm)."""
    if n1 <= 0 or n2 <= 0:
        return math.nan, math.nan, math.nan
    p1, p2 = s1 / n1, s2 / n2
    half = z * math.sqrt(p1 * (1 - p1) / n1 + p2 * (1 - p2) / n2)
    return p1 - p2, p1 - p2 - half, p1 - p2 + half


def _arm(report: dict[str, Any], name: str) -> dict[str, Any] | None:
    return next((r for r in report.get("rows", []) if r.get("arm") == name and r.get("episodes")), None)


def summarize(reports: Sequence[dict[str, Any]], guides: str = "guides", control: str = "control",
              base: str = "base", reflector: str = "guides_reflector",
              pairs: Sequence[tuple[str, str]] | None = None) -> dict[str, Any]:
    """One row per experiment and the mean gains (see the module docstring).

    pairs: (A, B) arm pairs for the paired comparisons (default: every arm against control and
        against GUIDES, :func:`guides_pl.experiments.paired.default_pairs`).
    """
    rows, gains, rel = [], [], []
    for rep in reports:
        arms = {k: _arm(rep, name) for k, name in
                (("base", base), ("control", control), ("guides", guides), ("reflector", reflector))}
        row: dict[str, Any] = {"experiment": rep.get("name"), "description": rep.get("description"),
                               "seeds": rep.get("seeds"), "source": rep.get("_path")}
        for key, arm in arms.items():
            row[key] = None if arm is None else {
                "successes": arm["successes"], "episodes": arm["episodes"], "success_rate": arm["success_rate"],
                "ci95": arm["success_ci95"], "epochs": arm.get("epochs")}
        g, c = arms["guides"], arms["control"]
        if g is not None and c is not None:
            d, lo, hi = difference_interval(g["successes"], g["episodes"], c["successes"], c["episodes"])
            row["gain"] = {"absolute": d, "ci95": [lo, hi],
                           "relative": (g["success_rate"] / c["success_rate"] - 1) if c["success_rate"] else math.nan}
            gains.append(d)
            if c["success_rate"]:
                rel.append(row["gain"]["relative"])
        else:
            row["gain"] = None
        row["paired"] = paired_comparisons(rep, pairs)
        row["primary"] = primary_test(rep, guides, control)
        rows.append(row)
    # the primary family: GUIDES − control, one test per experiment, Holm-adjusted together
    family = [r for r in rows if r["primary"] is not None]
    for r, adj in zip(family, holm_adjust([r["primary"]["mcnemar_p"] for r in family]), strict=True):
        r["primary"]["holm_p"] = adj
    return {"rows": rows, "primary_family": [r["experiment"] for r in family],
            "mean_absolute_gain": sum(gains) / len(gains) if gains else math.nan,
            "mean_relative_gain": sum(rel) / len(rel) if rel else math.nan,
            "n_experiments_in_mean": len(gains)}


def per_seed_differences(a: dict[tuple[int, int], bool], b: dict[tuple[int, int], bool]) -> dict[int, float]:
    """{training seed: success(A) − success(B)} over the episode seeds both arms have under it."""
    out: dict[int, float] = {}
    for seed in sorted({k[0] for k in set(a) & set(b)}):
        keys = [k for k in set(a) & set(b) if k[0] == seed]
        out[seed] = (sum(a[k] for k in keys) - sum(b[k] for k in keys)) / len(keys)
    return out


def primary_test(report: dict[str, Any], guides: str = "guides", control: str = "control") -> dict[str, Any] | None:
    """GUIDES − control of one experiment: the pooled paired test (McNemar, bootstrap), the
    difference per training seed and a t-test across training seeds; None without both arms."""
    a, b = arm_outcomes(report, guides), arm_outcomes(report, control)
    if not a or not b or not set(a) & set(b):
        return None
    seeds = per_seed_differences(a, b)
    return {"a": guides, "b": control, **compare(a, b), "per_seed": {str(k): v for k, v in seeds.items()},
            "across_seeds": across_seeds_test(list(seeds.values()))}


def format_primary(summary: dict[str, Any]) -> list[str]:
    """The primary family's table: pooled McNemar p, its Holm adjustment, per-seed differences."""
    rows = [r for r in summary["rows"] if r.get("primary")]
    if not rows:
        return []
    out = ["", f"Primary tests (GUIDES − control, one per experiment; Holm-adjusted over the {len(rows)} of them):", "",
           "| experiment | GUIDES − control, paired [95%] | McNemar p | Holm p | per training seed | across seeds: t-test p |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        p = r["primary"]
        lo, hi = p["bootstrap_ci95"]
        seeds = ", ".join(f"{k}: {100 * v:+.0f}" for k, v in p["per_seed"].items())
        across = p["across_seeds"]
        t = "n/a" if math.isnan(across["p"]) else f"{across['p']:.3f} (n = {across['seeds']})"
        out.append(f"| {r['experiment']} | {100 * p['difference']:+.0f} [{100 * lo:+.0f}, {100 * hi:+.0f}] | "
                   f"{p['mcnemar_p']:.3g} | {p['holm_p']:.3g} | {seeds} | {t} |")
    return out


def _cell(arm: dict[str, Any] | None) -> str:
    if arm is None:
        return "—"
    lo, hi = arm["ci95"]
    return f"{100 * arm['success_rate']:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}] (n={arm['episodes']})"


def format_markdown(summary: dict[str, Any]) -> str:
    """The headline table in GitHub Markdown."""
    lines = ["| experiment | base | control | GUIDES | GUIDES − control | GUIDES + Reflector |", "|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        gain = r["gain"]
        g = "—" if gain is None else (f"{100 * gain['absolute']:+.0f} pts [{100 * gain['ci95'][0]:+.0f}, "
                                      f"{100 * gain['ci95'][1]:+.0f}] ({100 * gain['relative']:+.0f}% rel.)")
        lines.append(f"| {r['experiment']} | {_cell(r['base'])} | {_cell(r['control'])} | {_cell(r['guides'])} | {g} | "
                     f"{_cell(r['reflector'])} |")
    m = summary
    if m["n_experiments_in_mean"]:
        lines += ["", f"Mean over {m['n_experiments_in_mean']} experiments: GUIDES − control = "
                      f"{100 * m['mean_absolute_gain']:+.1f} points absolute, {100 * m['mean_relative_gain']:+.1f}% relative."]
    return "\n".join(lines + format_primary(summary) + format_paired_section(summary)) + "\n"


def format_paired_section(summary: dict[str, Any]) -> list[str]:
    """The paired comparisons of every experiment, and which arms had no per-episode outcomes."""
    body, notes = [], []
    for r in summary["rows"]:
        paired = r.get("paired") or {"comparisons": [], "missing": []}
        body += format_paired(str(r["experiment"]), paired)
        if paired["missing"]:
            notes.append(f"{r['experiment']}: no per-episode outcomes for {', '.join(paired['missing'])} (a results.json "
                         "written before they were recorded, without its rollouts.json beside it; rerunning "
                         "`guides-pl experiment` reuses the cached rollouts and adds them)")
    if not body and not notes:
        return []
    lines = ["", "Paired comparisons (same episode seeds; pairs = training seeds × episode seeds both arms have; "
                 "MDD = the smallest difference this many pairs detects at the observed discordance):", ""]
    lines += (PAIRED_HEADER + body) if body else []
    return lines + [f"- {n}" for n in notes]


def plot_summary(summary: dict[str, Any], path: Path) -> Path:
    """Grouped bars (base, control, GUIDES, Reflector) per experiment, Wilson 95% error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [("base", "#bbbbbb"), ("control", "#777777"), ("guides", "#2a7ab9"), ("reflector", "#7fb3e0")]
    rows = summary["rows"]
    fig, ax = plt.subplots(figsize=(max(4.5, 2.2 * len(rows) + 1.0), 3.4))
    width = 0.2
    for j, (key, color) in enumerate(keys):
        xs, ys, err = [], [], [[], []]
        for i, r in enumerate(rows):
            arm = r[key]
            if arm is None:
                continue
            v = 100 * arm["success_rate"]
            xs.append(i + (j - 1.5) * width)
            ys.append(v)
            err[0].append(max(0.0, v - 100 * arm["ci95"][0]))
            err[1].append(max(0.0, 100 * arm["ci95"][1] - v))
        if xs:
            ax.bar(xs, ys, width, yerr=err, capsize=3, color=color, label=key)
    ax.set_xticks(range(len(rows)), [str(r["experiment"]).replace("_guides_vs_control", "") for r in rows])
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=4, loc="upper center")
    return save_figure(fig, path)


def write_summary(summary: dict[str, Any], out_prefix: str | Path) -> dict[str, Path]:
    """`<out_prefix>.json`, `.md` and `.png`, each written atomically."""
    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    return {
        "json": atomic_write_bytes(prefix.with_suffix(".json"), json.dumps(_clean(summary), indent=2).encode()),
        "markdown": atomic_write_bytes(prefix.with_suffix(".md"), format_markdown(summary).encode()),
        "png": plot_summary(summary, prefix.with_suffix(".png")),
    }
