"""The side-by-side table of an experiment: JSON, Markdown and a PNG bar chart.

Success is pooled over seeds (successes / episodes, Wilson 95% interval) and also given per seed,
so a reader sees both the estimate and its spread. The cost columns give each arm's wall time
per stage (train, rollout), summed over seeds. Each row keeps its per-episode outcomes
(`outcomes`: {training seed: {episode seed: 0/1}}) for the paired statistics of
`guides-pl analyze headline`. Training columns say how long each arm
trained (E_η and the rule behind it) and how big ψ_η is.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from guides_pl.atomic import atomic_output, atomic_write_bytes
from guides_pl.experiments.cache import file_sha256  # hashed once per file: the stages digested it already
from guides_pl.stats import wilson_interval

__all__ = ["build_report", "format_markdown", "wilson_interval", "write_report"]


def _mean(xs: Sequence[float]) -> float:
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(sum(xs) / len(xs)) if xs else math.nan


def build_report(cfg: Any, arms: Sequence[Any], records: dict[str, dict[int, dict[str, Any]]]) -> dict[str, Any]:
    """Rows of the table from the per-arm, per-seed records of `run_experiment`."""
    rows = []
    for arm in arms:
        per_seed = records.get(arm.name, {})
        succ = n = errors = 0
        seed_rates, query_rates, instr_ms, train_s, epochs = [], [], [], [], []
        # per-episode outcomes, for paired statistics across arms (guides_pl.experiments.paired)
        outcomes: dict[str, dict[str, int]] = {}
        guidance_stats: dict[str, list[float]] = {}  # the rollouts' guidance means, per seed
        # cost per stage, summed over seeds: as measured when the stage ran (fit time from
        # train.json, the rollouts' wall time) and this run's wall time (≈ 0 when cached)
        cost = {"train_s": 0.0, "rollout_s": 0.0, "train_wall_s": 0.0, "rollout_wall_s": 0.0}
        for seed, rec in per_seed.items():
            eps = (rec.get("rollouts") or {}).get("episodes") or []
            if eps:
                outcomes[str(seed)] = {str(int(e["seed"])): int(bool(e.get("success"))) for e in eps}
            summary = (rec.get("rollouts") or {}).get("summary") or {}
            if summary:
                succ += int(summary.get("successes", 0))
                n += int(summary.get("episodes", 0))
                errors += int(summary.get("errors", 0))
                seed_rates.append(summary.get("success_rate", math.nan))
                query_rates.append((summary.get("guidance") or {}).get("query_rate", math.nan))
                for k, v in (summary.get("guidance") or {}).items():
                    guidance_stats.setdefault(k, []).append(v)
                instr_ms.append((summary.get("time_per_step_ms") or {}).get("instructor", math.nan))
            train_s.append(rec.get("train_time_s"))
            if getattr(arm, "trains", True):  # an inference-only arm reuses another arm's training
                cost["train_s"] += float(rec.get("train_time_s") or 0.0)
                cost["train_wall_s"] += float(rec.get("train_wall_s") or 0.0)
            cost["rollout_s"] += float(summary.get("wall_time_s") or 0.0)
            cost["rollout_wall_s"] += float(rec.get("rollout_wall_s") or 0.0)
            if rec.get("schedule"):
                epochs.append(rec["schedule"]["epochs"])
        lo, hi = wilson_interval(succ, n) if n else (math.nan, math.nan)  # no rollouts: no interval
        first = next(iter(per_seed.values()), {})
        sched = first.get("schedule") or {}
        rows.append({
            "arm": arm.name, "description": arm.description, "kind": arm.kind, "guidance": arm.guidance,
            "train_from": arm.train_from, "rollout": arm.rollout,
            "episodes": n, "errors": errors,  # crashed / timed-out episodes, counted as failures
            "successes": succ, "success_rate": succ / n if n else math.nan, "success_ci95": [lo, hi],
            "success_per_seed": seed_rates, "seeds": sorted(per_seed),
            "epochs": epochs[0] if epochs else None, "schedule_rule": sched.get("rule"),
            "eta_params": first.get("eta_params") if arm.guidance == "aem" and arm.kind != "base" else 0,
            "theta_params": first.get("theta_params"),
            "eta_ratio": (first["eta_params"] / first["theta_params"]) if arm.guidance == "aem" and first.get("theta_params")
            else 0.0,
            "query_rate": _mean(query_rates), "instructor_ms_per_step": _mean(instr_ms), "train_time_s": _mean(train_s),
            "outcomes": outcomes, "guidance_stats": {k: _mean(v) for k, v in guidance_stats.items()}, "cost": cost,
            # the instruction's on-policy accuracy (agreement with the expert oracle, pooled over steps)
            "instruction_agreement": _pooled_agreement(per_seed.values()),
            "instruction_agreement_exact": _pooled_agreement(per_seed.values(), "instruction_agreement_exact"),
            "leverage": _leverage_summary(first.get("leverage")),
            "reflector": _reflector_summary(arm, per_seed),
        })
    total = {k: sum(r["cost"][k] for r in rows) for k in ("train_s", "rollout_s", "train_wall_s", "rollout_wall_s")}
    # the base's bytes, beside its path: results files of one experiment are combined by content
    # (guides_pl/experiments/combine.py), whatever folder each run kept the checkpoint in
    return {"name": cfg.name, "description": cfg.description, "config": cfg.source, "base_ckpt": cfg.base_ckpt,
            "base_ckpt_sha256": file_sha256(cfg.base_ckpt) if Path(cfg.base_ckpt).is_file() else None, "seeds": cfg.seeds, "rollout": cfg.rollout, "rows": rows,
            "cost": total}


def _pooled_agreement(records: Any, key: str = "instruction_agreement") -> float | None:
    """Pooled over the recorded steps of every seed: the phase verb's agreement (`key` default)
    or the whole text's (`instruction_agreement_exact`)."""
    agree = n = 0.0
    for rec in records:
        summary = (rec.get("rollouts") or {}).get("summary") or {}
        if summary.get("oracle_steps") and summary.get(key) is not None:
            agree += summary[key] * summary["oracle_steps"]
            n += summary["oracle_steps"]
    return agree / n if n else None


def _reflector_summary(arm: Any, per_seed: dict[int, dict[str, Any]]) -> dict[str, Any] | None:
    """A Reflector arm's trigger counts pooled over its episodes (the ReflectiveRolloutPolicy's
    `reflector_*` episode stats; the rate is triggered / Instructor answers), the changed answers
    checked against the fresh expert oracle (`revised_*`, where the arm records the agreement)
    and the execution log's size before its first seed's and after its last seed's episodes;
    None for other arms."""
    opts = getattr(arm, "rollout", None) or {}
    if not opts.get("reflector"):
        return None
    counts = {"steps": 0.0, "triggered": 0.0, "reprompted": 0.0, "no_examples": 0.0, "changed": 0.0}
    revised = {"checked": 0.0, "agree": 0.0, "agree_exact": 0.0, "before_agree": 0.0}
    logs, taus, checked = [], [], False
    for seed in sorted(per_seed):
        data = per_seed[seed].get("rollouts") or {}
        for e in data.get("episodes") or []:
            g = e.get("guidance") or {}
            for k in counts:
                counts[k] += float(g.get(f"reflector_{k}", 0.0))
            checked |= "revised_checked" in g
            for k in revised:
                revised[k] += float(g.get(f"revised_{k}", 0.0))
            if "reflector_tau" in g:  # the τ the workers used (a calibrated one resolved to its number)
                taus.append(float(g["reflector_tau"]))
        if data.get("reflector"):
            logs.append(data["reflector"])
    spec = opts["reflector"]
    given = spec.get("tau") if isinstance(spec, dict) else None
    return {**{k: int(v) for k, v in counts.items()},
            "trigger_rate": counts["triggered"] / counts["steps"] if counts["steps"] else None,
            "tau": _mean(taus) if taus else given if isinstance(given, int | float) else None,
            "tau_quantile": given.get("quantile") if isinstance(given, dict) else None,
            "log_start": logs[0].get("log_start") if logs else None, "log_end": logs[-1].get("log_end") if logs else None,
            "revised": {k: int(v) for k, v in revised.items()} if checked else None}


def _leverage_summary(lev: dict[str, Any] | None) -> dict[str, Any] | None:
    """The figures of `guidance_leverage` that a table row shows (first training seed)."""
    if not lev:
        return None
    val = lev.get("validation") or {}
    every, changed = val.get("all") or {}, val.get("changed") or {}
    return {
        "windows": every.get("n"), "changed_windows": changed.get("n"),
        "shuffled_translation_rel": (every.get("shuffled") or {}).get("translation_rel"),
        "shuffled_translation_rel_changed": (changed.get("shuffled") or {}).get("translation_rel"),
        "zero_translation_rel": (every.get("zero") or {}).get("translation_rel"),
        "shuffled_gripper_flips": (every.get("shuffled") or {}).get("gripper_flips"),
        "loss": every.get("loss"),
    }


def _pct(x: float | None) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}"


def format_markdown(report: dict[str, Any]) -> str:
    """A GitHub Markdown table, one row per arm."""
    head = ["arm", "episodes", "success %", "95% CI", "per seed %", "epochs (rule)", "|eta|", "|eta|/|theta| %",
            "query rate", "instructor ms/step", "train s", "rollout s"]
    lines = [f"### {report['name']}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in report["rows"]:
        lo, hi = r["success_ci95"]
        per = ", ".join(_pct(x) for x in r["success_per_seed"]) or "n/a"
        ep = "—" if r["epochs"] is None else f"{r['epochs']} ({r['schedule_rule']})"
        qr = "—" if math.isnan(r["query_rate"]) else f"{r['query_rate']:.2f}"
        ims = "—" if math.isnan(r["instructor_ms_per_step"]) else f"{r['instructor_ms_per_step']:.2f}"
        episodes = str(r["episodes"]) + (f" ({r['errors']} errored)" if r.get("errors") else "")
        lines.append("| " + " | ".join([
            r["arm"], episodes, _pct(r["success_rate"]), f"[{_pct(lo)}, {_pct(hi)}]", per, ep,
            f"{r['eta_params']:,}" if r["eta_params"] else "0", f"{100 * r['eta_ratio']:.2f}", qr, ims,
            *_cost_cells(r.get("cost")),
        ]) + " |")
    lines += ["", f"Base checkpoint `{report['base_ckpt']}`, seeds {report['seeds']}, rollouts "
              f"{ {k: report['rollout'][k] for k in ('n_episodes', 'horizon', 'seed') if k in report['rollout']} }."]
    lines += _leverage_lines(report["rows"])
    lines += _reflector_lines(report["rows"])
    c = report.get("cost")
    if c:
        lines += ["", f"Cost (wall seconds, summed over seeds; train = the fit, rollout = all episodes of the arm, as "
                      f"measured when each stage ran): train {c['train_s']:.0f} s, rollout {c['rollout_s']:.0f} s, "
                      f"total {c['train_s'] + c['rollout_s']:.0f} s. This run (cached stages reused): train stage "
                      f"{c['train_wall_s']:.0f} s, rollout stage {c['rollout_wall_s']:.0f} s."]
    return "\n".join(lines) + "\n"


def _leverage_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Does the instruction steer the action, and is it right on-policy? One row per arm that has
    either figure."""
    shown = [r for r in rows if r.get("leverage") or r.get("instruction_agreement") is not None]
    if not shown:
        return []
    head = ["arm", "Δa shuffled g (% of |a|, all / label-change windows)", "Δa g = 0 (%)", "gripper flips shuffled",
            "val loss true / shuffled / g = 0", "instruction = expert oracle, phase verb / whole text (on-policy %)"]
    out = ["", "Guidance leverage (validation windows; translation |Δaction| relative to |a|) and the instruction's "
               "on-policy accuracy:", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in shown:
        lev = r.get("leverage") or {}
        loss = lev.get("loss") or {}
        cells = [r["arm"],
                 f"{_pct(lev.get('shuffled_translation_rel'))} / {_pct(lev.get('shuffled_translation_rel_changed'))}"
                 if lev else "—",
                 _pct(lev.get("zero_translation_rel")) if lev else "—",
                 _pct(lev.get("shuffled_gripper_flips")) if lev else "—",
                 " / ".join(f"{loss[k]:.2f}" if loss.get(k) is not None else "n/a" for k in ("true", "shuffled", "zero"))
                 if loss else "—",
                 f"{_pct(r.get('instruction_agreement'))} / {_pct(r.get('instruction_agreement_exact'))}"]
        out.append("| " + " | ".join(cells) + " |")
    return out


def _reflector_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Per Reflector arm: how often it fired and how the execution log grew over the arm."""
    out = []
    for r in rows:
        rf = r.get("reflector")
        if not rf:
            continue

        def size(s: dict[str, Any] | None) -> str:
            return "n/a" if not s else f"{s['records']} records, {s['bytes'] / 1e6:.2f} MB"

        tau = "" if rf.get("tau") is None else f" at tau {rf['tau']:.4g}"
        if rf.get("tau_quantile") is not None:
            tau += f" (calibrated for a trigger rate of {_pct(rf['tau_quantile'])}%)"
        out += ["", f"Reflector ({r['arm']}): fired on {rf['triggered']} of {rf['steps']} Instructor answers"
                    f"{tau} (trigger rate {_pct(rf['trigger_rate'])}%), re-prompted {rf['reprompted']}, "
                    f"{rf['no_examples']} with nothing to retrieve; execution log {size(rf.get('log_start'))} at the "
                    f"start of the arm, {size(rf.get('log_end'))} at the end."]
        rev = rf.get("revised")
        if rf.get("changed") is not None:
            out[-1] += f" It changed {rf['changed']} answers."
        if rev and rev["checked"]:
            n = rev["checked"]
            out[-1] += (f" Of the {n} changed answers the fresh expert oracle checked, {rev['agree']} agree with it by "
                        f"phase verb ({_pct(rev['agree'] / n)}%; whole text {rev['agree_exact']}), where the "
                        f"Instructor's own answers agreed in {rev['before_agree']} ({_pct(rev['before_agree'] / n)}%).")
    return out


def _cost_cells(cost: dict[str, float] | None) -> list[str]:
    if not cost:
        return ["—", "—"]
    return [f"{cost['train_s']:.0f}" if cost["train_s"] else "—", f"{cost['rollout_s']:.0f}" if cost["rollout_s"] else "—"]


def _clean(x: Any) -> Any:
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def plot_report(report: dict[str, Any], path: Path) -> Path:
    """Bar chart of success per arm with Wilson 95% error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["rows"]
    names = [r["arm"] for r in rows]
    rates = [0.0 if math.isnan(r["success_rate"]) else 100 * r["success_rate"] for r in rows]
    err = [[max(0.0, v - (0 if math.isnan(r["success_ci95"][0]) else 100 * r["success_ci95"][0])) for v, r in zip(rates, rows, strict=True)],
           [max(0.0, (0 if math.isnan(r["success_ci95"][1]) else 100 * r["success_ci95"][1]) - v) for v, r in zip(rates, rows, strict=True)]]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(rows) + 1.5), 3.2))
    colors = ["#999999" if r["guidance"] == "none" or r["kind"] == "base" else "#2a7ab9" for r in rows]
    ax.bar(names, rates, yerr=err, capsize=4, color=colors)
    for i, (r, v) in enumerate(zip(rows, rates, strict=True)):
        ax.text(i, v + 1, f"{v:.0f}% (n={r['episodes']})", ha="center", va="bottom", fontsize=7)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.set_title(report["name"])
    plt.setp(ax.get_xticklabels(), rotation=20, ha="right")
    return save_figure(fig, path)


def save_figure(fig: Any, path: Path, dpi: int = 120) -> Path:
    """Lay out, write atomically as PNG, and close a matplotlib figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return path


def write_report(report: dict[str, Any], out_dir: str | Path) -> dict[str, Path]:
    """results.json, results.md and results.png under `out_dir`."""
    out_dir = Path(out_dir)
    paths = {
        "json": atomic_write_bytes(out_dir / "results.json", json.dumps(_clean(report), indent=2).encode()),
        "markdown": atomic_write_bytes(out_dir / "results.md", format_markdown(report).encode()),
    }
    paths["png"] = plot_report(report, out_dir / "results.png")
    return paths
