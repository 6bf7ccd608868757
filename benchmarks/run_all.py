"""The project's performance table: runs the benchmarks in one go and prints one table of ratios.

    python benchmarks/run_all.py [--quick] [--data lift.hdf5] [--only dataloader,policy_latency] [--extra]

Each benchmark measures guides-pl against its peer side by side in the same run and hands its
figure back as a `RESULT {json}` line (`result_line.py`); this script prints their own tables as
they run, then one table of every figure with the date, the machine and its load average
(ratios, never absolute timings, compare across runs: shared machines drift by ±20% or more).
The training rows are interleaved: the two loops ran in one process in alternating short blocks,
so load drifts hit both alike; the ratio is the ratio of the two sides' medians, and the figure
gives the lowest and highest ratio within a pair of blocks.
The peers are built as their own training / rollout scripts build them (see each docstring).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (name, script, arguments, what it compares); `--data` is passed to those marked with True.
CORE = [
    ("dataloader", "dataloader.py", [], True, "loader samples/s vs robomimic SequenceDataset"),
    # both training lines: our Lightning loop and robomimic's run_epoch in alternating blocks (ABBA)
    ("train_cpu", "train_throughput.py", ["--presets", "cpu"], True,
     "BC-T training, CPU preset, vs robomimic run_epoch, interleaved"),
    ("train_full", "train_throughput.py", ["--presets", "full"], True,
     "BC-T training, embed 512 x 6 layers, vs robomimic run_epoch, interleaved"),
    ("diffusion_sampling", "diffusion_sampling.py", [], False,
     "DP action chunk vs LeRobot's port of the reference UNet ($DP_PEER_PATH); DDIM-10 vs DDPM-100"),
    ("policy_latency", "policy_latency.py", [], True, "BC-T ms per action vs robomimic RolloutPolicy"),
    # 200 steps: one whole Lift episode (its horizon), so the per-episode first query is weighted as in a rollout
    ("guided_split", "rollouts.py", ["--guided-split", "--steps", "200"], False, "guided vs base rollout step"),
]
EXTRA = [
    ("rollouts", "rollouts.py", [], False, "rollout episodes/s: 2 workers vs 1"),
    ("guidance_overhead", "guidance_overhead.py", [], False, "policy step with cached guidance vs without"),
    ("gate_rate", "gate_rate.py", [], False, "Instructor queries per step with the similarity gate"),
    ("finetune_cost", "finetune_cost.py", [], False, "GUIDES fine-tune wall clock vs base training"),
    ("memory_topk", "memory_topk.py", [], False, "execution-log top-k latency at 1M entries"),
]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, torch {torch.__version__}"


def run(script: str, args: list[str]) -> tuple[int, list[dict], float]:
    """Run one benchmark, echoing its output; (return code, its RESULT records, seconds)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, str(HERE / script), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)
    results = []
    assert proc.stdout is not None
    for line in proc.stdout:
        print(line, end="", flush=True)
        if line.startswith("RESULT "):
            results.append(json.loads(line[len("RESULT "):]))
    return proc.wait(), results, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default="", help="comma-separated names (see CORE / EXTRA in this file)")
    p.add_argument("--extra", action="store_true", help="also the benchmarks outside the ratio table")
    p.add_argument("--quick", action="store_true", help="pass --quick to every benchmark")
    p.add_argument("--data", help="low-dim Lift HDF5 for the data-reading benchmarks (default: each collects)")
    args = p.parse_args(argv)
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    start = datetime.datetime.now().astimezone()
    load0 = os.getloadavg()
    rows, status = [], []
    for name, script, extra_args, takes_data, what in CORE + (EXTRA if args.extra else []):
        if only and name not in only:
            continue
        print(f"\n=== {name}: {what} ===", flush=True)
        cmd = list(extra_args) + (["--quick"] if args.quick else [])
        if takes_data and args.data:
            cmd += ["--data", args.data]
        rc, results, secs = run(script, cmd)
        status.append(f"{name}: rc={rc}, {secs:.0f} s")
        rows += results or [{"figure": what, "ours": "—", "peer": "—", "ratio": float("nan"), "goal": f"(rc={rc})"}]
    load1 = os.getloadavg()
    print(f"\n## Performance table — {start:%Y-%m-%d %H:%M %Z}")
    print(f"machine: {machine()}; load average (1 min) {load0[0]:.1f} at start, {load1[0]:.1f} at end")
    print(f"command: python benchmarks/run_all.py {' '.join(argv if argv is not None else sys.argv[1:])}\n")
    print("training rows: INTERLEAVED, both loops timed in alternating blocks in one process; ratio = ratio of "
          "the medians, the lowest-highest ratio within a pair in the figure\n")
    print("| figure | guides-pl | peer | ratio | goal |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['figure']} | {r['ours']} | {r['peer']} | {r['ratio']:.2f}x | {r['goal']} |")
    print("\n" + "; ".join(status))
    return 0 if all("rc=0" in s for s in status) else 1


if __name__ == "__main__":
    sys.exit(main())
