"""Reports of rollout runs: a fixed-width success table, a result JSON, a bar-chart PNG.

The table holds only seed-determined numbers (no timings), so two runs with the same seeds
print the same table byte for byte.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from guides_pl.atomic import atomic_output, atomic_write_bytes
from guides_pl.evaluation.results import RolloutResult


def _pct(x: float) -> str:
    return "  n/a" if math.isnan(x) else f"{100 * x:5.1f}"


def format_table(results: Sequence[RolloutResult], names: Sequence[str] | None = None) -> str:
    """One row per run: task, episodes, success rate with its Wilson 95% interval, mean length,
    mean return, and how many episodes ended by an error (not by the policy failing)."""
    names = list(names) if names is not None else [r.task for r in results]
    rows = []
    for name, r in zip(names, results, strict=True):
        s = r.summary()
        lo, hi = s["success_ci95"]
        rows.append([
            name, str(s["episodes"]), f"{_pct(s['success_rate'])}%", f"[{_pct(lo)}, {_pct(hi)}]",
            "n/a" if math.isnan(s["mean_length"]) else f"{s['mean_length']:.1f}",
            "n/a" if math.isnan(s["mean_return"]) else f"{s['mean_return']:.3f}", str(s["errors"]),
        ])
    header = ["task", "episodes", "success", "95% CI", "mean length", "mean return", "errors"]
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h) for i, h in enumerate(header)]
    fmt = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True)))  # noqa: E731
    lines = [fmt(header), "  ".join("-" * w for w in widths), *(fmt(row) for row in rows)]
    return "\n".join(lines)


def format_details(result: RolloutResult) -> str:
    """Timing split, guidance stats and failure reasons of one run (these vary between runs)."""
    s = result.summary()
    parts = [f"{result.task}: {s['episodes']} episodes in {s['wall_time_s']:.1f} s "
             f"({s['episodes_per_s']:.3f} episodes/s, {result.n_workers} workers)"]
    if "time_per_step_ms" in s:
        t = s["time_per_step_ms"]
        parts.append(f"  per step: env {t['env']:.2f} ms, policy {t['policy']:.2f} ms, instructor {t['instructor']:.2f} ms")
    if "guidance" in s:
        parts.append("  guidance: " + ", ".join(f"{k} {v:.3g}" for k, v in s["guidance"].items()))
    parts.append("  end reasons: " + ", ".join(f"{k} {v}" for k, v in s["reasons"].items()))
    for e in result.episodes:
        if e.failed_by_error:
            parts.append(f"  episode {e.index} (seed {e.seed}): {e.reason}")
    for w in result.worker_events:
        parts.append(f"  worker {w.worker} (pid {w.pid}) {w.kind}, exit code {w.exitcode}, episode {w.episode} rerun")
    return "\n".join(parts)


def write_json(results: Sequence[RolloutResult], path: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """All runs (summary + per-episode records) as JSON; NaN becomes null."""

    def clean(x: Any) -> Any:
        if isinstance(x, float) and math.isnan(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        return x

    doc = {"runs": [r.to_dict() for r in results], **(extra or {})}
    return atomic_write_bytes(Path(path), json.dumps(clean(doc), indent=2).encode())


def plot_success(results: Sequence[RolloutResult], path: str | Path, names: Sequence[str] | None = None,
                 title: str = "Rollout success rate") -> Path:
    """Bar chart of success rates with Wilson 95% error bars (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(names) if names is not None else [r.task for r in results]
    rates = [0.0 if math.isnan(r.success_rate) else 100 * r.success_rate for r in results]
    lows = [100 * r.success_interval[0] for r in results]
    highs = [100 * r.success_interval[1] for r in results]
    err = [[max(0.0, v - lo) for v, lo in zip(rates, lows, strict=True)], [max(0.0, hi - v) for v, hi in zip(rates, highs, strict=True)]]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(results) + 2), 3.5), dpi=120)
    bars = ax.bar(range(len(results)), rates, yerr=err, capsize=4, color="#4C72B0")
    for bar, r, hi in zip(bars, results, highs, strict=True):  # label above the error bar, not on it
        ax.annotate(f"{r.n_success}/{r.n_episodes}", (bar.get_x() + bar.get_width() / 2, hi),
                    xytext=(0, 3), textcoords="offset points", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(results)), names, rotation=20 if len(results) > 3 else 0, ha="right" if len(results) > 3 else "center")
    ax.set_ylim(0, 112)
    ax.set_ylabel("success rate (%)")
    ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path
