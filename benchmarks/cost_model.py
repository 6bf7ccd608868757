"""Predicted wall time of an experiment from measured per-stage costs, on N cores and M GPUs.

Input: a costs JSON written by `cost_measure.py` (per arm role: env, policy, Instructor query x
queries per step, oracle look-ahead per env step; reset per episode; worker start-up per
rollout run; seconds per fine-tune step and the fit's overhead; what an experiment spends
outside its stages). Measure it on the machine you predict for (a quiet one gives quiet
figures); nothing else here is machine-specific.

The runner's schedule (`guides_pl.experiments.runner.run_experiment`): for each seed, the
training arms are fine-tuned one after another, then each arm is rolled out over its own worker
pool (W workers, each one process on one core) before the next arm starts; the base checkpoint
is rolled out once. So one experiment's wall time is

    other + sum over (seed, training arm) of [epochs x steps/epoch x step_s / gpu_speedup + fit overhead]
          + sum over rollout runs of [start-up + runner overhead
                                      + episodes x (reset + L x (env + policy + q x query + oracle)) / p]

with p = min(W, N cores, episodes) and L the mean episode length (measured per role: it depends
on how often the policy succeeds early). Per-step costs are per worker, measured with the
calibration run's W workers on its machine's load; they hold for another W as long as each
worker has a core. A GPU only shortens fine-tuning (the env steps on the CPU): `--gpu-speedup`
is the fine-tune step's CPU/GPU ratio, an input (not measured here: no GPU on this machine).

    python benchmarks/cost_model.py predict --costs costs.json --config exp.yaml [--seeds 1] [--episodes 16]
    python benchmarks/cost_model.py check --costs costs.json --config exp.yaml --wall 420
    python benchmarks/cost_model.py seed-table --costs costs.json --cores 2 16 64 --gpus 0 0 8
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cost_measure import arm_role


@dataclass
class Plan:
    """What an experiment runs: (arm name, role, trains) per arm, seeds, episodes, horizon, W."""

    arms: list[tuple[str, str, bool]]
    seeds: list[int]
    episodes: int
    horizon: int
    workers: int


@dataclass
class Row:
    """One stage: `count` units costing `work_s` in all (one worker's time), `seconds` of wall."""

    stage: str
    unit: str  # "ms" or "s": how the mean unit cost prints
    count: float
    work_s: float
    seconds: float

    @property
    def unit_cost(self) -> str:
        mean = self.work_s / self.count if self.count else 0.0
        return f"{1e3 * mean:.2f} ms" if self.unit == "ms" else f"{mean:.2f} s"


def plan_from_config(path: str, arms: list[str] | None = None, seeds: list[int] | None = None,
                     episodes: int | None = None, horizon: int | None = None, workers: int | None = None) -> Plan:
    """The plan of `guides-pl experiment --config path` with its command-line overrides."""
    from guides_pl.experiments.experiment_config import load_experiment

    cfg = load_experiment([path])
    chosen = [a for a in cfg.arms if arms is None or a.name in arms]
    rows = [(a.name, arm_role({"kind": a.kind, "guidance": a.guidance}), a.trains) for a in chosen]
    r = cfg.rollout
    return Plan(rows, list(seeds if seeds is not None else cfg.seeds), int(episodes or r.get("n_episodes", 50)),
                int(horizon or r.get("horizon", 400)), int(workers if workers is not None else r.get("n_workers", 1)))


def _role_costs(costs: dict[str, Any], name: str, role: str) -> dict[str, Any]:
    roles = costs["roles"]
    got = roles.get(name) or roles.get(role)
    if got is None:
        raise SystemExit(f"costs: no measured costs for arm {name!r} (role {role!r}); have {sorted(roles)}")
    return got


def episode_length(rc: dict[str, float], horizon: int, length_fraction: float | None) -> float:
    """Mean steps per episode: `length_fraction` x horizon when given, else the measured mean
    length scaled to the new horizon (the same share of the horizon)."""
    if length_fraction is not None:
        return length_fraction * horizon
    h = rc.get("horizon") or horizon
    return min(float(horizon), rc["mean_length"] * horizon / h)


def predict(costs: dict[str, Any], plan: Plan, cores: int, gpus: int = 0, gpu_speedup: float = 1.0,
            length_fraction: float | None = None, env_ms: float | None = None,
            epochs: float | None = None) -> list[Row]:
    """Per-stage wall-time contributions (seconds) of `plan` on `cores` cores and `gpus` GPUs;
    `env_ms` replaces the measured env step (another task's), `epochs` the measured fine-tune
    epochs E_eta (the schedule's rule decides them: PAC, clamped to min_epochs)."""
    rows: dict[str, Row] = {}

    def add(stage: str, unit: str, count: float, work_s: float, par: float = 1.0) -> None:
        r = rows.setdefault(stage, Row(stage, unit, 0.0, 0.0, 0.0))
        r.count += count
        r.work_s += work_s
        r.seconds += work_s / par

    speed = gpu_speedup if gpus > 0 else 1.0
    p = max(1, min(max(1, plan.workers), cores, plan.episodes))
    for seed_i, _ in enumerate(plan.seeds):
        for name, role, trains in plan.arms:
            c = _role_costs(costs, name, role)
            if trains:
                t = c["train"]
                if t is None:
                    raise SystemExit(f"costs: arm {name!r} trains but its role has no measured fine-tune")
                n = (epochs or t["epochs"]) * t["steps_per_epoch"]
                add("fine-tune step", "ms", n, n * t["step_s"] / speed)
                add("fine-tune fixed (fit start, checkpoint)", "s", 1, t["overhead_s"])
            if role == "base" and seed_i > 0:
                continue  # the base checkpoint is rolled out once
            rc = c["rollout"]
            length = episode_length(rc, plan.horizon, length_fraction)
            steps = plan.episodes * length
            env = rc["env_ms"] if env_ms is None else env_ms
            add("env step", "ms", steps, steps * env / 1e3, p)
            add("policy step (+ AEM, agreement record)", "ms", steps, steps * rc["policy_ms"] / 1e3, p)
            q = steps * rc["queries_per_step"]
            add("Instructor query (render + generate) x gate rate", "ms", q, q * rc["query_ms"] / 1e3, p)
            add("expert-oracle look-ahead (shadow), per env step", "ms", steps, steps * rc["oracle_ms"] / 1e3, p)
            add("episode reset + bookkeeping", "s", plan.episodes, plan.episodes * rc["reset_s"], p)
            add("rollout worker start-up", "s", 1, rc["startup_s"])
            add("runner overhead (env args, digest, JSON)", "s", 1, rc.get("runner_overhead_s", 0.0))
    n_guides = sum(1 for _ in plan.seeds for _, role, trains in plan.arms if trains and role == "guides")
    other = costs.get("other_s", 0.0)
    cal = max(1, costs.get("guides_trainings", 1))
    fixed = costs.get("startup_s", 0.0)  # process start (measured by a dry run), the rest per GUIDES training
    add("other (process start; leverage + report per GUIDES arm)", "s", 1,
        fixed + max(0.0, other - fixed) * n_guides / cal)
    return list(rows.values())


def print_table(rows: list[Row], title: str) -> float:
    total = sum(r.seconds for r in rows)
    print(f"\n{title}\n| stage | unit cost | count | predicted s | share |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r.stage} | {r.unit_cost} | {r.count:,.0f} | {r.seconds:,.1f} | {100 * r.seconds / total:.1f}% |")
    print(f"| **total** | | | **{total:,.1f}** ({total / 3600:.2f} h) | |")
    return total


def seed_table(costs: dict[str, Any], cores: int, gpus: int, gpu_speedup: float, tasks: int = 24, archs: int = 2,
               seeds: int = 3, episodes: int = 50, horizon: int = 450, length_fraction: float | None = None,
               workers: int = 2, env_ms: float | None = None, epochs: float | None = None,
               step_s: float | None = None) -> dict[str, float]:
    """The seed's table (tasks x architectures x {control, GUIDES} x seeds x episodes): one
    experiment per (task, architecture), independent, packed onto the machine. CPU work (rollout
    worker-seconds, and fine-tunes when there is no GPU) spreads over the cores; with GPUs the
    fine-tunes spread over them (one fine-tune per GPU at a time). Returns hours."""
    plan = Plan([("control", "control", True), ("guides", "guides", True)], list(range(seeds)), episodes, horizon, 1)
    if step_s is not None:  # another model's fine-tune step (e.g. the full-size BC-T)
        costs = {**costs, "roles": {k: {**v, "train": {**v["train"], "step_s": step_s} if v.get("train") else None}
                                    for k, v in costs["roles"].items()}}
    rows = predict(costs, plan, cores=1, gpus=gpus, gpu_speedup=gpu_speedup, length_fraction=length_fraction,
                   env_ms=env_ms, epochs=epochs)
    train = sum(r.seconds for r in rows if r.stage.startswith("fine-tune"))
    other = sum(r.seconds for r in rows if r.stage.startswith("other"))
    rollout_core_s = sum(r.seconds for r in rows) - train - other  # one worker: worker-seconds
    n_exp = tasks * archs
    starts = sum(r.seconds for r in rows if r.stage.startswith("rollout worker")) * (workers - 1)  # per extra worker
    cpu = n_exp * (rollout_core_s + starts + other + (train if gpus == 0 else 0.0))
    wall = max(cpu / cores, n_exp * train / gpus if gpus else 0.0)
    return {"cores": cores, "gpus": gpus, "experiments": n_exp, "episodes": n_exp * 2 * seeds * episodes,
            "rollout_core_h": n_exp * rollout_core_s / 3600, "train_h": n_exp * train / 3600, "wall_h": wall / 3600}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("predict", "check"):
        s = sub.add_parser(name)
        s.add_argument("--config", required=True, help="experiment YAML")
        s.add_argument("--arms", nargs="+")
        s.add_argument("--seeds", nargs="+", type=int)
        s.add_argument("--episodes", type=int)
        s.add_argument("--horizon", type=int)
        s.add_argument("--workers", type=int)
        s.add_argument("--epochs", type=float, help="fine-tune epochs E_eta (default: the measured ones)")
    check = sub.choices["check"]
    check.add_argument("--wall", type=float, required=True, help="the run's measured wall time, s")
    st = sub.add_parser("seed-table")
    st.add_argument("--horizon", type=int, default=450, help="mean task horizon (RoboCasa: 200-700 steps)")
    st.add_argument("--length-fraction", type=float, help="mean episode length / horizon (default: measured)")
    st.add_argument("--env-ms", type=float, help="env step ms (default: the calibration task's)")
    st.add_argument("--workers", type=int, default=2, help="rollout workers per experiment")
    st.add_argument("--epochs", type=float, help="fine-tune epochs E_eta (the seed: 100; default: measured)")
    st.add_argument("--step-s", type=float, help="fine-tune step seconds (default: measured)")
    for s in sub.choices.values():
        s.add_argument("--costs", type=Path, required=True, help="JSON from cost_measure.py")
        s.add_argument("--cores", type=int, nargs="+", default=[2])
        s.add_argument("--gpus", type=int, nargs="+", default=[0])
        s.add_argument("--gpu-speedup", type=float, default=1.0, help="fine-tune step CPU time / GPU time (assumed)")
    args = p.parse_args(argv)
    costs = json.loads(args.costs.read_text())
    if len(args.gpus) not in (1, len(args.cores)):
        p.error("--gpus: one value or one per --cores value")
    gpus = args.gpus * len(args.cores) if len(args.gpus) == 1 else args.gpus
    if args.cmd == "seed-table":
        print("| cores | GPUs | experiments | episodes | rollout core-h | fine-tune h | predicted wall h | days |")
        print("|---|---|---|---|---|---|---|---|")
        for n, m in zip(args.cores, gpus, strict=True):
            r = seed_table(costs, n, m, args.gpu_speedup, horizon=args.horizon, length_fraction=args.length_fraction,
                           workers=args.workers, env_ms=args.env_ms, epochs=args.epochs, step_s=args.step_s)
            print(f"| {n} | {m} | {r['experiments']} | {r['episodes']:,} | {r['rollout_core_h']:,.0f} | "
                  f"{r['train_h']:,.1f} | {r['wall_h']:,.0f} | {r['wall_h'] / 24:,.1f} |")
        return 0
    plan = plan_from_config(args.config, args.arms, args.seeds, args.episodes, args.horizon, args.workers)
    for n, m in zip(args.cores, gpus, strict=True):
        total = print_table(predict(costs, plan, n, m, args.gpu_speedup, epochs=args.epochs),
                            f"{args.config}: arms {[a[0] for a in plan.arms]}, seeds {plan.seeds}, {plan.episodes} "
                            f"episodes, horizon {plan.horizon}, {plan.workers} workers, {n} cores, {m} GPUs")
        if args.cmd == "check":
            err = total / args.wall - 1
            verdict = "within" if abs(err) <= 0.25 else "outside"
            print(f"\npredicted {total:.0f} s vs measured {args.wall:.0f} s: {100 * err:+.1f}% ({verdict} ±25%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
