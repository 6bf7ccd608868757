"""The project's performance table: runs every benchmark in one go and prints their tables.

    python benchmarks/run_all.py [--quick] [--only dataloader,rollouts]

Each benchmark measures its target against the named baseline in the same run (ratios, never
absolute timings compared across runs: these machines drift by up to ±20%).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (script, what it compares, goal)
BENCHMARKS = [
    ("dataloader.py", "data loader samples/s: ours vs robomimic SequenceDataset", ">= 2x"),
    ("train_throughput.py", "BC-Transformer training samples/s: ours vs robomimic 0.3 loop", ">= 1.3x"),
    ("diffusion_sampling.py", "action sampling latency: DDIM-10 vs DDPM-100", ">= 8x"),
    ("rollouts.py", "rollout episodes/s: 2 workers vs 1", ">= 1.7x"),
    ("guidance_overhead.py", "policy step time with cached guidance vs without", "<= 5% overhead"),
    ("gate_rate.py", "Instructor queries per step with the similarity gate", "<= 0.15"),
    ("finetune_cost.py", "GUIDES fine-tune wall clock vs base training", "report"),
    ("memory_topk.py", "execution-log top-k latency at 1M entries", "< 10 ms"),
]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default="", help="Comma-separated script names (without .py) to run.")
    p.add_argument("--quick", action="store_true", help="Pass --quick to benchmarks that support it.")
    args = p.parse_args()
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    summary = []
    for script, what, goal in BENCHMARKS:
        name = script[:-3]
        if only and name not in only:
            continue
        path = HERE / script
        if not path.exists():
            summary.append((name, what, goal, "not present"))
            continue
        print(f"\n=== {name}: {what} (goal {goal}) ===", flush=True)
        cmd = [sys.executable, str(path)] + (["--quick"] if args.quick else [])
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, text=True)
        status = f"rc={proc.returncode}, {time.perf_counter() - t0:.0f} s"
        summary.append((name, what, goal, status))
    print("\n| benchmark | compares | goal | run |\n|---|---|---|---|")
    for row in summary:
        print("| " + " | ".join(row) + " |")
    return 0 if all("rc=0" in r[3] for r in summary if r[3] != "not present") else 1


if __name__ == "__main__":
    sys.exit(main())
