"""Instructor queries per step with the similarity gate vs querying every step (goal: ≤ 0.15).

One GUIDES checkpoint and one Instructor, rolled out on the same episode seeds under several
gates, in one run:

* every step: τ_sim = 1.0 (cos ≤ 1 always holds), the cost GUIDES pays without a gate;
* previous: the paper's gate, τ_sim = 0.95, each frame compared with the one before;
* last_query: τ_sim = 0.95, each frame compared with the frame of the last query (catches
  slow drift that frame-to-frame similarity at 20 Hz never sees).

Prints queries per step (total queries / total steps), Instructor ms per step, the ratio of
Instructor time to the every-step baseline, and the success rate of each (the gate must not
buy its savings with success).

    python benchmarks/gate_rate.py                          # shipped zoo models on Lift
    python benchmarks/gate_rate.py --ckpt runs/.../guides.ckpt --instructor runs/instructor/tiny_lift
    python benchmarks/gate_rate.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

GATES = {  # name -> from_spec options
    "every step (τ_sim = 1.0)": {"tau_sim": 1.0, "gate_reference": "previous"},
    "previous frame (τ_sim = 0.95)": {"tau_sim": 0.95, "gate_reference": "previous"},
    "last query (τ_sim = 0.95)": {"tau_sim": 0.95, "gate_reference": "last_query"},
}


def measure(ckpt: str, instructor: str, options: dict, episodes: int, horizon: int, seed: int, workers: int) -> dict:
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
    from guides_pl.evaluation.specs import PolicySpec, env_args_from_checkpoint

    spec = PolicySpec("guided", ckpt, {"source": "instructor", "instructor": {"checkpoint": instructor, "camera": "agentview"},
                                       "gate": "phi", "seed": seed, **options})
    cfg = RolloutConfig(n_episodes=episodes, horizon=horizon, seed=seed, n_workers=workers)
    result = run_rollouts(spec, env_args_from_checkpoint(ckpt), cfg)
    eps = result.episodes
    steps = sum(e.length for e in eps)
    queries = sum(float((e.guidance or {}).get("instructor_queries", 0.0)) for e in eps)
    return {
        "options": options, "episodes": len(eps), "steps": steps, "queries": queries,
        "queries_per_step": queries / max(steps, 1),
        "instructor_ms_per_step": 1e3 * sum(e.time_instructor_s for e in eps) / max(steps, 1),
        "policy_ms_per_step": 1e3 * sum(e.time_policy_s for e in eps) / max(steps, 1),
        "success_rate": result.success_rate, "success_ci95": list(result.success_interval),
        "errors": sum(e.failed_by_error for e in eps),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", default="zoo:lift-bct-guides", help="GUIDES checkpoint (path or zoo:NAME)")
    p.add_argument("--instructor", default="zoo:lift-instructor-tiny", help="Instructor folder/archive or zoo:NAME")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="3 episodes of 120 steps")
    p.add_argument("--json", help="write the measurements here")
    args = p.parse_args(argv)
    if args.quick:
        args.episodes, args.horizon = 3, 120

    import torch

    torch.set_num_threads(1)
    from guides_pl.zoo.resolve import resolve_path

    ckpt, instructor = resolve_path(args.ckpt), resolve_path(args.instructor)
    print(f"GUIDES checkpoint {args.ckpt}, Instructor {args.instructor}; {args.episodes} episodes x <= {args.horizon} "
          f"steps, seeds {args.seed}..{args.seed + args.episodes - 1}, load average {os.getloadavg()[0]:.1f}", flush=True)
    rows = {name: measure(ckpt, instructor, opts, args.episodes, args.horizon, args.seed, args.workers)
            for name, opts in GATES.items()}
    base = next(iter(rows.values()))
    print("\n| gate | steps | queries | queries/step | Instructor ms/step | vs every step | success | errors |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        ratio = r["instructor_ms_per_step"] / base["instructor_ms_per_step"] if base["instructor_ms_per_step"] else float("nan")
        lo, hi = r["success_ci95"]
        print(f"| {name} | {r['steps']} | {r['queries']:.0f} | {r['queries_per_step']:.3f} | {r['instructor_ms_per_step']:.2f} "
              f"| {ratio:.2f}x | {r['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] | {r['errors']} |")
    gated = [r for name, r in rows.items() if "0.95" in name]
    best = min(r["queries_per_step"] for r in gated)
    print(f"\nlowest gated query rate: {best:.3f} queries/step (goal <= 0.15): {'met' if best <= 0.15 else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps({"ckpt": args.ckpt, "instructor": args.instructor, "rows": rows}, indent=2))
    return 0 if not any(r["errors"] for r in rows.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
