"""Rollout throughput: episodes/s with 1 vs 2 worker processes, same policy and seeds, one run.

    python benchmarks/rollouts.py                       # tiny BC-Transformer trained on fresh Lift demos
    python benchmarks/rollouts.py --ckpt runs/lift/last.ckpt --episodes 20 --horizon 200
    python benchmarks/rollouts.py --policy replay --quick

Prints, per worker count: wall time, episodes/s over the whole run (worker start-up included)
and in steady state (from the first episode handed out to the last result), the speedup of 2
workers over 1 (goal >= 1.7x on 2 cores), and the per-step time split (env, policy, instructor).
Both runs must give identical per-episode outcomes (checked). CPU s (this process plus its
workers) shows whether the machine had free cores: on a saturated machine 2 workers cannot be
faster, whatever the runner does.

`--guided-split` instead measures, in this process, the per-step split of a guided rollout
(`guides_pl.guidance.rollout_policy.from_spec`: GUIDES checkpoint, Instructor source, φ gate, the
Instructor's camera rendered lazily on query steps, as workers run it) against a base rollout (the
base checkpoint, low-dim env) over the same steps (`guided_split.py`).

    python benchmarks/rollouts.py --guided-split --steps 120
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


def train_tiny_bc(dataset: Path, out: Path) -> Path:
    """A small BC-Transformer trained for a few gradient steps: realistic policy cost per step."""
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.lightning_modules import BCTransformerModule

    pl.seed_everything(0)
    dm = RobomimicDataModule(str(dataset), obs_keys=LOW_DIM, frame_stack=10, seq_length=1, batch_size=16)
    module = BCTransformerModule(config=dict(context_length=10, embed_dim=64, num_layers=2, num_heads=4),
                                 epoch_every_n_steps=10, lr=1e-3)
    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, datamodule=dm)
    path = out / "bench_bc.ckpt"
    trainer.save_checkpoint(path)
    return path


def measure(spec, env_args, n_workers: int, episodes: int, horizon: int, seed: int) -> dict:
    import resource

    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts

    usage = lambda: sum(  # noqa: E731 - CPU seconds of this process and its joined workers
        u.ru_utime + u.ru_stime for u in (resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)))
    cpu0 = usage()
    dispatched: list[float] = []
    finished: list[float] = []
    cfg = RolloutConfig(n_episodes=episodes, horizon=horizon, seed=seed, n_workers=n_workers,
                        terminate_on_success=False)  # fixed-length episodes: equal work per episode
    result = run_rollouts(spec, env_args, cfg, on_episode_start=lambda *_: dispatched.append(time.perf_counter()),
                          on_result=lambda _: finished.append(time.perf_counter()))
    cpu_s = usage() - cpu0
    s = result.summary()
    steady = max(finished) - min(dispatched)
    return {
        "workers": n_workers, "wall_s": result.wall_time_s, "episodes_per_s": s["episodes_per_s"],
        "steady_s": steady, "steady_episodes_per_s": episodes / steady, "time_per_step_ms": s["time_per_step_ms"],
        "steps": s["steps"], "outcomes": [(e.success, e.length, round(e.episode_return, 9)) for e in result.episodes],
        "restarts": len(result.worker_events), "errors": s["errors"], "cpu_s": cpu_s,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", help="policy checkpoint to roll out (default: train a tiny BC-Transformer)")
    p.add_argument("--policy", choices=("bc", "replay"), default="bc", help="without --ckpt: which policy")
    p.add_argument("--dataset", help="Lift demos to train on / replay (default: collect 4 now)")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--quick", action="store_true", help="6 episodes of 60 steps")
    p.add_argument("--json", help="write the measurements here")
    p.add_argument("--guided-split", action="store_true", help="per-step split of a guided vs a base rollout")
    p.add_argument("--steps", type=int, default=120, help="--guided-split: env steps per arm")
    args = p.parse_args(argv)
    if args.guided_split:
        from guided_split import main as split_main

        return split_main(steps=min(args.steps, 60) if args.quick else args.steps, seed=args.seed)
    if args.quick:
        args.episodes, args.horizon = 6, 60

    import torch

    torch.set_num_threads(1)
    from guides_pl.evaluation.specs import PolicySpec, env_args_from_checkpoint, env_args_from_dataset

    tmp = Path(tempfile.mkdtemp(prefix="bench_rollouts_"))
    dataset = Path(args.dataset) if args.dataset else None
    if args.ckpt is None and dataset is None:
        from guides_pl.envs.collect import collect

        dataset = collect(task="Lift", n_episodes=4, out_path=tmp / "lift.hdf5", seed=0, workers=1, progress=False)
    if args.ckpt:
        spec, env_args, what = PolicySpec("checkpoint", args.ckpt), env_args_from_checkpoint(args.ckpt), args.ckpt
    elif args.policy == "replay":
        spec, env_args, what = PolicySpec("replay", options={"dataset": str(dataset)}), env_args_from_dataset(dataset), "demo replay"
    else:
        ckpt = train_tiny_bc(dataset, tmp)
        spec, env_args, what = PolicySpec("checkpoint", str(ckpt)), env_args_from_checkpoint(ckpt), "tiny BC-Transformer (embed 64, 2 layers, context 10)"

    print(f"policy: {what}; {args.episodes} episodes x {args.horizon} steps, seeds {args.seed}..{args.seed + args.episodes - 1}; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}", flush=True)
    runs = [measure(spec, env_args, w, args.episodes, args.horizon, args.seed) for w in args.workers]
    print("\n| workers | wall s | CPU s | episodes/s | steady episodes/s | env ms/step | policy ms/step | instructor ms/step |")
    print("|---|---|---|---|---|---|---|---|")
    for r in runs:
        t = r["time_per_step_ms"]
        print(f"| {r['workers']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['episodes_per_s']:.3f} | {r['steady_episodes_per_s']:.3f} "
              f"| {t['env']:.2f} | {t['policy']:.2f} | {t['instructor']:.2f} |")
    base = runs[0]
    for r in runs[1:]:
        print(f"\nspeedup {r['workers']} vs {base['workers']} workers: {r['episodes_per_s'] / base['episodes_per_s']:.2f}x "
              f"overall, {r['steady_episodes_per_s'] / base['steady_episodes_per_s']:.2f}x steady state (goal >= 1.7x)")
    same = all(r["outcomes"] == base["outcomes"] for r in runs)
    print(f"identical per-episode outcomes across worker counts: {same}")
    if args.json:
        Path(args.json).write_text(json.dumps({"policy": what, "runs": runs, "identical": same}, indent=2))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
