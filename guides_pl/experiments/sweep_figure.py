"""The instruction-accuracy figure: success vs the accuracy of the instructions the policy got.

From one experiment's results.json: every arm whose rollout source is `source` (default the
expert oracle) is a point at accuracy 1 − corrupt_p (its `rollout.corrupt_p`, 0 when absent),
or at 1 − the measured corruption rate when the rollouts recorded it; success with its Wilson
95% interval. The control arm (no guidance) is drawn as a horizontal band for reference.
`guides-pl analyze sweep results.json --out docs/results/<name>_sweep` writes .png, .json, .md.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from guides_pl.atomic import atomic_write_bytes
from guides_pl.experiments.experiment_report import _clean, save_figure


def sweep_points(report: dict[str, Any], source: str = "expert_oracle") -> list[dict[str, Any]]:
    """One point per arm rolled out with `source`, sorted by accuracy. The sweep varies
    `corrupt_p` alone, so its points share one oracle: arms are grouped by their own `oracle`
    options (`{every_step: true}` for the fresh oracle, `{recover: ...}`, ...), and the group that
    holds the corrupted arms is the sweep (the fresh oracle's p = 0 arm with its p > 0 arms; a
    gated oracle arm beside them is another source, not the sweep's p = 0)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in report.get("rows", []):
        ro = r.get("rollout") or {}
        if ro.get("source") != source or not r.get("episodes"):
            continue
        p = float(ro.get("corrupt_p") or 0.0)
        measured = (r.get("guidance_stats") or {}).get("corrupt_rate")
        groups.setdefault(json.dumps(ro.get("oracle") or {}, sort_keys=True), []).append({
            "arm": r["arm"], "corrupt_p": p, "accuracy_nominal": 1.0 - p,
            "accuracy": 1.0 - float(measured) if measured is not None else 1.0 - p,
            "accuracy_measured": measured is not None,
            "successes": r["successes"], "episodes": r["episodes"], "success_rate": r["success_rate"],
            "ci95": list(r["success_ci95"]),
        })
    if not groups:
        return []
    points = max(groups.values(), key=lambda g: (sum(x["corrupt_p"] > 0 for x in g), len(g)))
    return sorted(points, key=lambda x: x["accuracy"])


def _reference(report: dict[str, Any], arm: str) -> dict[str, Any] | None:
    r = next((r for r in report.get("rows", []) if r.get("arm") == arm and r.get("episodes")), None)
    return None if r is None else {"arm": arm, "success_rate": r["success_rate"], "ci95": list(r["success_ci95"]),
                                   "episodes": r["episodes"]}


def build_sweep(report: dict[str, Any], source: str = "expert_oracle", reference: str = "control") -> dict[str, Any]:
    """The figure's data: the points and the reference arm; ValueError when there is no point."""
    points = sweep_points(report, source)
    if not points:
        raise ValueError(f"{report.get('_path', report.get('name'))}: no arm with rollout source {source!r} "
                         "(the sweep arms set rollout: {source: ..., corrupt_p: ...})")
    return {"experiment": report.get("name"), "source": source, "points": points,
            "reference": _reference(report, reference)}


def plot_sweep(sweep: dict[str, Any], path: Path) -> Path:
    """Success (%) vs instruction accuracy (%), Wilson 95% bars; the reference arm as a band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = sweep["points"]
    xs = [100 * p["accuracy"] for p in pts]
    ys = [100 * p["success_rate"] for p in pts]
    err = [[max(0.0, y - 100 * p["ci95"][0]) for y, p in zip(ys, pts, strict=True)],
           [max(0.0, 100 * p["ci95"][1] - y) for y, p in zip(ys, pts, strict=True)]]
    fig, ax = plt.subplots(figsize=(4.6, 3.4))
    ref = sweep.get("reference")
    if ref is not None:
        ax.axhspan(100 * ref["ci95"][0], 100 * ref["ci95"][1], color="#999999", alpha=0.2, lw=0)
        ax.axhline(100 * ref["success_rate"], color="#777777", ls="--", lw=1,
                   label=f"{ref['arm']} (no guidance), n={ref['episodes']}")
    ax.errorbar(xs, ys, yerr=err, fmt="o-", color="#2a7ab9", capsize=4, label=f"GUIDES + {sweep['source']}")
    for x, y, p in zip(xs, ys, pts, strict=True):
        ax.annotate(f"n={p['episodes']}", (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel("instruction accuracy (%)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.set_xlim(min([40.0, *xs]) - 5, 105)
    ax.set_title(str(sweep.get("experiment")), fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    return save_figure(fig, path)


def format_sweep(sweep: dict[str, Any]) -> str:
    """A Markdown table of the points."""
    lines = ["| arm | corrupt p | instruction accuracy | success | Wilson 95% |", "|---|---|---|---|---|"]
    for p in sweep["points"]:
        acc = f"{100 * p['accuracy']:.1f}%" + ("" if p["accuracy_measured"] else " (nominal)")
        lines.append(f"| {p['arm']} | {p['corrupt_p']:g} | {acc} | {p['successes']}/{p['episodes']} "
                     f"({100 * p['success_rate']:.0f}%) | [{100 * p['ci95'][0]:.0f}, {100 * p['ci95'][1]:.0f}] |")
    ref = sweep.get("reference")
    if ref is not None and not math.isnan(ref["success_rate"]):
        lines += ["", f"Reference: {ref['arm']} {100 * ref['success_rate']:.0f}% "
                      f"[{100 * ref['ci95'][0]:.0f}, {100 * ref['ci95'][1]:.0f}] (n={ref['episodes']})."]
    return "\n".join(lines) + "\n"


def write_sweep(sweep: dict[str, Any], out_prefix: str | Path) -> dict[str, Path]:
    """`<out_prefix>.png`, `.json` and `.md`, each written atomically."""
    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    return {"png": plot_sweep(sweep, prefix.with_suffix(".png")),
            "json": atomic_write_bytes(prefix.with_suffix(".json"), json.dumps(_clean(sweep), indent=2).encode()),
            "markdown": atomic_write_bytes(prefix.with_suffix(".md"), format_sweep(sweep).encode())}
