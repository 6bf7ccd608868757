"""The log that grows from success, as a curve: GUIDES + Reflector episodes in successive batches
on one execution log, success per batch against the log's size (the seed's lifelong adaptation).

Batch b runs episodes `b*E .. b*E+E-1` (seeds `seed + index`, so no batch repeats another's
initial states) with the reflective rollout policy on the same store; each successful episode's
final (condition, instruction) pairs enter the log (`Reflector.end_episode`: deduplicated,
capped by `max_records`, with run, episode and step as provenance) before the next batch starts.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["plot_batches", "run_batches"]


def _batch_row(b: int, result: Any, before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    eps = result.episodes
    stats = [e.guidance or {} for e in eps]

    def total(key: str) -> float:
        return float(sum(s.get(key, 0.0) for s in stats))

    steps, triggered = total("reflector_steps"), total("reflector_triggered")
    return {"batch": b, "episodes": len(eps), "successes": int(sum(e.success for e in eps)),
            "success_rate": sum(e.success for e in eps) / len(eps) if eps else None,
            "episode_indices": [e.index for e in eps], "errors": [e.reason for e in eps if e.failed_by_error],
            "log_records_before": before["records"], "log_records_after": after["records"],
            "log_pairs_seen_after": after["pairs_seen"], "instructor_queries": steps, "triggered": triggered,
            "reprompted": total("reflector_reprompted"), "changed": total("reflector_changed"),
            "trigger_rate": triggered / steps if steps else None, "wall_time_s": result.wall_time_s}


def run_batches(checkpoint: str, reflector: Mapping[str, Any], guided: Mapping[str, Any], batches: int,
                episodes_per_batch: int, horizon: int, seed: int = 0, n_workers: int = 1,
                out: str | os.PathLike[str] | None = None,
                on_batch: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run `batches` batches of `episodes_per_batch` episodes on one log; returns the rows.

    Args:
        checkpoint: GUIDES checkpoint (local path) with an Instructor source.
        reflector: `ReflectorConfig` fields; `store` is the log every batch reads and grows.
        guided: options of `guides_pl.guidance.rollout_policy.from_spec` (instructor, gate, ...).
        out: folder for `batches.json` (rewritten after every batch) and `batches.png`.
    """
    from guides_pl.atomic import atomic_write_bytes
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
    from guides_pl.evaluation.specs import PolicySpec, env_args_from_checkpoint
    from guides_pl.reflector.loop import ReflectorConfig
    from guides_pl.reflector.memory.store import log_size

    for name, v in (("batches", batches), ("episodes_per_batch", episodes_per_batch), ("horizon", horizon)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a whole number >= 1, got {v!r}")
    cfg = ReflectorConfig.load(dict(reflector))  # bad fields fail before any episode runs
    run = cfg.run_id or "batches"
    env_args = env_args_from_checkpoint(checkpoint)
    summary: dict[str, Any] = {"checkpoint": checkpoint, "store": cfg.store, "reflector": dict(reflector),
                               "guided": dict(guided), "episodes_per_batch": episodes_per_batch, "horizon": horizon,
                               "seed": seed, "rows": []}
    out_dir = None if out is None else Path(out)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    for b in range(batches):
        before = log_size(cfg.store)
        indices = list(range(b * episodes_per_batch, (b + 1) * episodes_per_batch))
        # provenance of stored pairs: run "<run>-b<batch>", episode = its order in the batch's worker
        spec = PolicySpec("reflective", checkpoint, {**dict(guided), "reflector": {**dict(reflector), "run_id": f"{run}-b{b}"}})
        config = RolloutConfig(n_episodes=len(indices), episode_indices=indices, horizon=horizon, seed=seed,
                               n_workers=n_workers)
        result = run_rollouts(spec, env_args, config, task=f"batch {b}")
        row = _batch_row(b, result, before, log_size(cfg.store))
        summary["rows"].append(row)
        if out_dir is not None:
            atomic_write_bytes(out_dir / "batches.json", (json.dumps(summary, indent=2) + "\n").encode())
        if on_batch is not None:
            on_batch(row)
    if out_dir is not None and summary["rows"]:
        summary["plot"] = str(plot_batches(summary["rows"], out_dir / "batches.png"))
        atomic_write_bytes(out_dir / "batches.json", (json.dumps(summary, indent=2) + "\n").encode())
    return summary


def plot_batches(rows: list[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Success rate of each batch against the log's size when the batch started (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from guides_pl.atomic import atomic_write_bytes

    x = [r["log_records_before"] for r in rows]
    y = [r["success_rate"] if r["success_rate"] is not None else float("nan") for r in rows]
    fig, ax = plt.subplots(figsize=(4.5, 3.2), dpi=120)
    ax.plot(x, y, marker="o")
    for r, xi, yi in zip(rows, x, y, strict=True):
        ax.annotate(f"b{r['batch']} (n={r['episodes']})", (xi, yi), textcoords="offset points", xytext=(4, 4),
                    fontsize=7)
    ax.set_xlabel("execution-log records at batch start")
    ax.set_ylabel("success rate of the batch")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
