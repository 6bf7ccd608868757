"""Per-stage costs of an experiment, read from what `guides-pl experiment` already recorded.

The input of `cost_model.py`: one JSON of measured costs per arm role (`base`, `control`,
`guides`, or an arm's own name), so the model can be re-run with costs measured on another
(quiet, larger) machine. Everything here is read from one experiment's output folder:

* `rollouts.json` per arm (and seed): `time_env_s`, `time_policy_s`, `time_instructor_s` and
  `time_total_s` of every episode, the rollout policy's `guidance` stats (`source_calls`,
  `lazy_render_time_s`, `oracle_time_s`), the runner's `wall_time_s` and `n_workers`;
* `train.json` per arm and seed: `train_time_s`, `epochs_trained`; its `logs/*/metrics.csv`:
  the last gradient step (steps per epoch);
* `results.json`: each arm's stage wall times (`train_wall_s`, `rollout_wall_s`).

Stages per env step: env step, policy step (with the cached AEM embedding and the agreement
record; without the Instructor's render and the shadow oracle), Instructor query (lazy render +
generate) x queries per step, expert-oracle look-ahead (shadow). Per episode: reset and
bookkeeping (`time_total_s` minus the step loop). Per rollout run: worker start-up (wall time
minus the episodes' time spread over the workers). Per fine-tune: seconds per gradient step and
the fit's fixed overhead. Per experiment: what the stages do not cover (process start,
leverage, report), given the run's measured wall time.

    python benchmarks/cost_measure.py --results /tmp/costmodel/expA/calib --wall 412 --out costs.json
    python benchmarks/cost_measure.py --env-steps Lift Stack Door --steps 100 --out env_costs.json
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")


def arm_role(row: dict[str, Any]) -> str:
    """`base` (the base checkpoint as it is), `control` (no guidance) or `guides` (AEM guidance)."""
    if row.get("kind") == "base":
        return "base"
    return "control" if row.get("guidance") == "none" else "guides"


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise SystemExit(f"{path}: cannot read the experiment record ({err})") from err


def rollout_costs(rollouts: dict[str, Any]) -> dict[str, float]:
    """Per-stage costs of one arm's rollout run (one `rollouts.json`)."""
    eps = rollouts["episodes"]
    if not eps:
        raise ValueError("rollouts.json: no episodes")
    steps = sum(e["length"] for e in eps)
    g = [e.get("guidance") or {} for e in eps]
    render = sum(x.get("lazy_render_time_s", 0.0) for x in g)
    oracle = sum(x.get("oracle_time_s", 0.0) for x in g)
    calls = sum(x.get("source_calls", 0.0) for x in g)
    env, pol, ins = (sum(e[k] for e in eps) for k in ("time_env_s", "time_policy_s", "time_instructor_s"))
    total = sum(e["time_total_s"] for e in eps)
    workers = max(1, min(int(rollouts.get("n_workers") or 1), len(eps)))
    wall = float(rollouts["summary"]["wall_time_s"])
    # the worker's split (evaluation.worker): time_env_s holds the lazy render, time_policy_s
    # holds neither the Instructor, the render nor the shadow oracle
    return {
        "env_ms": 1e3 * (env - render) / steps,
        "policy_ms": 1e3 * pol / steps,
        "query_ms": 1e3 * (ins + render) / calls if calls else 0.0,
        "queries_per_step": calls / steps,
        "oracle_ms": 1e3 * oracle / steps,
        "reset_s": (total - env - pol - ins - oracle) / len(eps),
        "mean_length": steps / len(eps),
        "horizon": float(rollouts.get("horizon") or 0),
        "startup_s": max(0.0, wall - total / workers),
        "episodes": float(len(eps)),
        "workers": float(workers),
    }


def last_step(log_dir: Path) -> int | None:
    """The last gradient step logged under `log_dir` (Lightning CSVLogger metrics.csv)."""
    best = None
    for f in sorted(log_dir.glob("logs/*/metrics.csv")):
        with f.open() as fh:
            for row in csv.DictReader(fh):
                if row.get("step"):
                    best = max(best or 0, int(float(row["step"])))
    return best


def train_costs(seed_dir: Path, train_wall_s: float, allow_reused: bool = False) -> dict[str, float] | None:
    """Seconds per gradient step and fixed overhead of one fine-tune (`train.json` + its log)."""
    rec_path = seed_dir / "train.json"
    if not rec_path.is_file():
        return None
    rec = _read_json(rec_path)
    epochs = int(rec.get("epochs_trained") or rec["schedule"]["epochs"])
    step = last_step(seed_dir)
    if step is None or not rec.get("train_time_s"):
        return None
    if train_wall_s < 0.5 * float(rec["train_time_s"]) and not allow_reused:
        raise SystemExit(f"{rec_path}: this fine-tune was reused from an earlier run (stage {train_wall_s:.1f} s): "
                         "measure costs on a run that ran every stage")
    n_steps = step + 1
    return {"epochs": float(epochs), "steps_per_epoch": n_steps / epochs,
            "step_s": float(rec["train_time_s"]) / n_steps,
            "overhead_s": max(0.0, train_wall_s - float(rec["train_time_s"]))}


def _mean_dicts(items: list[dict[str, float]]) -> dict[str, float]:
    return {k: statistics.fmean(d[k] for d in items) for k in items[0]}


def _rows_of_partial_run(root: Path) -> dict[str, Any]:
    """results.json's rows for a run still going (no report yet): every arm folder with finished
    stages, its role from its records; stage walls unknown (their overheads read 0)."""
    rows, seeds = [], set()
    for arm in sorted(d for d in root.iterdir() if d.is_dir()):
        if (arm / "rollouts.json").is_file():
            rows.append({"arm": arm.name, "kind": "base", "seeds": [0]})
            continue
        done = sorted(d for d in arm.glob("seed_*") if (d / "rollouts.json").is_file() and (d / "train.json").is_file())
        if done:
            rec = _read_json(done[0] / "train.json")
            arm_seeds = [int(d.name.split("_", 1)[1]) for d in done]
            seeds.update(arm_seeds)
            rows.append({"arm": arm.name, "kind": "finetune", "guidance": rec.get("guidance", "aem"), "seeds": arm_seeds})
    return {"rows": rows, "seeds": sorted(seeds) or [0]}


def experiment_costs(root: Path, wall_s: float | None = None, allow_reused: bool = False,
                     partial: bool = False) -> dict[str, Any]:
    """Costs per arm role (averaged over seeds and over arms of one role) of the experiment in
    `root` (the folder holding results.json). `allow_reused`: take the per-step and per-episode
    costs of stages the last run reused from an earlier one (their stage overheads read 0)."""
    report = _read_json(root / "results.json") if not partial else _rows_of_partial_run(root)
    roles: dict[str, dict[str, list[dict[str, float]]]] = {}
    stage_wall = 0.0
    n_aem = 0
    for row in report["rows"]:
        role = arm_role(row)
        name = row["arm"]
        seeds = row.get("seeds") or report["seeds"]
        cost = row.get("cost") or {}
        stage_wall += float(cost.get("train_wall_s") or 0) + float(cost.get("rollout_wall_s") or 0)
        n_seeds = max(1, len(seeds))
        dirs = [root / name] if role == "base" else [root / name / f"seed_{s}" for s in seeds]
        for d in dirs:
            r = roles.setdefault(role, {"rollout": [], "train": []})
            if (d / "rollouts.json").is_file():
                rollouts = _read_json(d / "rollouts.json")
                stage = float(cost.get("rollout_wall_s") or 0) / len(dirs)
                if stage < 0.5 * float(rollouts["summary"]["wall_time_s"]) and not (allow_reused or partial):
                    raise SystemExit(f"{d / 'rollouts.json'}: {name}'s rollouts were reused from an earlier run "
                                     f"(stage {stage:.1f} s): measure costs on a run that ran every stage")
                rc = rollout_costs(rollouts)
                rc["runner_overhead_s"] = max(0.0, stage - float(rollouts["summary"]["wall_time_s"]))
                r["rollout"].append(rc)
            if row.get("train_from") is None and role != "base":
                tc = train_costs(d, float(cost.get("train_wall_s") or 0) / n_seeds, allow_reused or partial)
                if tc:
                    r["train"].append(tc)
                    n_aem += role == "guides"
    out: dict[str, Any] = {"source": str(root), "roles": {}}
    for role, parts in roles.items():
        out["roles"][role] = {"rollout": _mean_dicts(parts["rollout"]) if parts["rollout"] else None,
                              "train": _mean_dicts(parts["train"]) if parts["train"] else None}
    if wall_s is not None:
        other = max(0.0, wall_s - stage_wall)
        out["measured_wall_s"] = wall_s
        out["other_s"] = other  # process start, leverage of each GUIDES arm, report
        out["guides_trainings"] = n_aem
    return out


def env_step_costs(tasks: list[str], steps: int, seed: int = 0) -> dict[str, dict[str, float]]:
    """Env step and reset time per task (low-dim obs, no camera), small random actions."""
    import numpy as np

    from guides_pl.envs.factory import default_env_args, make_env

    out = {}
    rng = np.random.default_rng(seed)
    for task in tasks:
        env = make_env(default_env_args(task), seed=seed)
        t0 = time.perf_counter()
        env.reset(seed=seed)
        reset_s = time.perf_counter() - t0
        times = []
        for _ in range(steps):
            a = rng.uniform(-0.1, 0.1, size=env.action_dim)
            t0 = time.perf_counter()
            env.step(a)
            times.append(time.perf_counter() - t0)
        env.close()
        out[task] = {"env_ms": 1e3 * statistics.median(times), "env_ms_mean": 1e3 * statistics.fmean(times),
                     "reset_s": reset_s}
        print(f"{task}: env step {out[task]['env_ms']:.1f} ms (median of {steps}), reset {reset_s:.2f} s", flush=True)
    return out


def dry_run_seconds(config: str) -> float:
    """Wall time of `guides-pl experiment --config config --dry-run`: the command's process start,
    imports and config validation, which every run pays once."""
    import subprocess

    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "guides_pl.cli", "experiment", "--config", config, "--dry-run"],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", type=Path, help="an experiment's folder (holds results.json)")
    p.add_argument("--wall", type=float, help="the experiment command's measured wall time, s")
    p.add_argument("--config", help="the experiment's YAML: its `--dry-run` is timed as the process start-up")
    p.add_argument("--startup-s", type=float, help="the process start-up, measured already (instead of --config)")
    p.add_argument("--env-steps", nargs="+", metavar="TASK", help="also time env steps of these tasks")
    p.add_argument("--steps", type=int, default=100, help="env steps per task for --env-steps")
    p.add_argument("--allow-reused", action="store_true",
                   help="also read stages the last run reused from an earlier one (per-step costs only)")
    p.add_argument("--partial", action="store_true",
                   help="a run still going (no results.json): the arms whose stages finished")
    p.add_argument("--out", type=Path, required=True, help="costs JSON to write")
    args = p.parse_args(argv)
    if not args.results and not args.env_steps:
        p.error("give --results and/or --env-steps")
    out: dict[str, Any] = experiment_costs(args.results, args.wall, args.allow_reused, args.partial) if args.results else {"roles": {}}
    if args.startup_s is not None:
        out["startup_s"] = args.startup_s
    elif args.config:
        out["startup_s"] = dry_run_seconds(args.config)
    out["load_average"] = list(os.getloadavg())
    out["cores"] = os.cpu_count()
    out["measured_at"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    if args.env_steps:
        out["env_per_task"] = env_step_costs(args.env_steps, args.steps)
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(json.dumps(out, indent=2))
    tmp.replace(args.out)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
