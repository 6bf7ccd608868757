"""Success rate of the scripted experts over seeded episodes (a benchmark, not a test).

The episodes are exactly the first N attempts `guides-pl collect --seed S` would make, so the
rate measured here is the rate a collection sees.

    python benchmarks/experts.py --episodes 100 --workers 2
    python benchmarks/experts.py --tasks Lift Door --episodes 20 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Sequence

os.environ.setdefault("MUJOCO_GL", "egl")

DEFAULT_TASKS = ("Lift", "Stack", "PickPlaceCan", "Door", "NutAssemblySquare")


def measure(task: str, episodes: int, seed: int, workers: int, variety: float) -> dict[str, object]:
    from guides_pl.envs.collect import iter_attempts

    start = time.perf_counter()
    lengths, failures = [], []
    for k, ep in iter_attempts(task, seed, episodes, workers=workers, variety=variety, record=False):
        lengths.append(len(ep.dones))
        if not ep.success:
            failures.append(ep.seed)
        if (k + 1) % 10 == 0 and k + 1 < episodes:
            print(f"  {task}: {k + 1 - len(failures)}/{k + 1} so far", file=sys.stderr, flush=True)
    wall = time.perf_counter() - start
    return {
        "task": task,
        "episodes": episodes,
        "successes": episodes - len(failures),
        "success_rate": (episodes - len(failures)) / episodes,
        "mean_steps": sum(lengths) / episodes,
        "max_steps": max(lengths),
        "failed_episode_seeds": failures,
        "wall_s": wall,
        "steps_per_s": sum(lengths) / wall,
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS))
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--variety", type=float, default=1.0)
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = p.parse_args(argv)
    # `kill` unwinds like Ctrl-C, so the worker pool is terminated with us
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))

    rows = []
    print(f"{'task':<20}{'success':>12}{'rate':>8}{'steps/ep':>10}{'max':>6}{'wall s':>9}{'steps/s':>9}")
    for task in args.tasks:
        r = measure(task, args.episodes, args.seed, args.workers, args.variety)
        rows.append(r)
        print(f"{task:<20}{r['successes']:>7}/{r['episodes']:<4}{100 * r['success_rate']:>7.0f}%"
              f"{r['mean_steps']:>10.0f}{r['max_steps']:>6}{r['wall_s']:>9.0f}{r['steps_per_s']:>9.0f}"
              + (f"  failed seeds: {r['failed_episode_seeds']}" if r["failed_episode_seeds"] else ""), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"seed": args.seed, "variety": args.variety, "results": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
