"""Convergence curve of a training run: rollout success and validation loss vs epoch.

    python benchmarks/convergence.py --run runs/lift_base/checkpoints --points 5 \\
        --episodes 20 --horizon 200 --seed 2000 --workers 2 --out docs/results/lift_convergence
    python benchmarks/convergence.py --ckpt a.ckpt --ckpt b.ckpt ... --out /tmp/conv

Takes the run's `epoch=N.ckpt` checkpoints (and `last.ckpt`; `configs/trainer/cpu.yaml` keeps one
every 10 epochs, `cpu_every_epoch.yaml` every epoch), picks `--points` of them spread evenly over
the schedule (always the first and the last), and for each: rolls it out on the same episode seeds
(`seed + i`, the evaluation layer's runner) and computes its validation loss on the data module it
was trained with (rebuilt from the checkpoint's `datamodule_hyper_parameters`; `--data` replaces
its paths). The x axis is the checkpoint's `epochs_trained` (robomimic epochs when the run defined
an epoch as N gradient steps). Writes `<out>.json`, `<out>.md` and `<out>.png` (two panels:
success with Wilson 95% intervals, validation loss), each atomically.

The curve chooses E, so its episodes are selection episodes (`--seed`, default 2000): seeds in
the test range (7000 and up, `guides_pl.experiments.selection`) are refused. The record ends with
the convergence rule's verdict on the last checkpoint (validation loss within 1% over the last 20%
of epochs, success flat there on the same episodes: `selection.convergence_verdict`); the point at
80% of the schedule is always measured.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

from guides_pl.experiments.selection import (  # noqa: E402
    SELECTION_SEED,
    TEST_SEED,
    convergence_verdict,
    format_verdict,
    in_test_range,
)


def find_checkpoints(run: str | Path) -> list[Path]:
    """`epoch=*.ckpt` and `last.ckpt` under `run` (recursively); best.ckpt is a duplicate, left out."""
    run = Path(run)
    if not run.is_dir():
        raise ValueError(f"{run}: not a directory (expected a training run's checkpoint folder)")
    found = sorted(p for p in run.rglob("*.ckpt") if p.name.startswith("epoch=") or p.name == "last.ckpt")
    if not found:
        raise ValueError(f"{run}: no epoch=*.ckpt or last.ckpt checkpoints")
    return found


def _metadata(path: Path) -> dict[str, Any]:
    import torch

    ckpt = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    meta = dict(ckpt.get("guides_pl") or {})
    if not meta:
        raise ValueError(f"{path}: no checkpoint['guides_pl'] metadata (not a guides-pl base-policy checkpoint)")
    return {"epochs_trained": int(meta.get("epochs_trained", ckpt.get("epoch", 0))),
            "global_step": int(meta.get("global_step", ckpt.get("global_step", 0))),
            "datamodule": ckpt.get("datamodule_hyper_parameters")}


def select_points(items: Sequence[dict[str, Any]], points: int | None) -> list[dict[str, Any]]:
    """`points` items spread evenly over the schedule (first and last kept); one per epoch."""
    by_epoch: dict[int, dict[str, Any]] = {}
    for it in sorted(items, key=lambda x: (x["epochs_trained"], x["global_step"])):
        by_epoch[it["epochs_trained"]] = it  # last.ckpt and epoch=N.ckpt of the same epoch: one point
    unique = list(by_epoch.values())
    if points is None or points >= len(unique):
        return unique
    if points < 2:
        return unique[-1:]
    idx = {round(i * (len(unique) - 1) / (points - 1)) for i in range(points)}
    # the convergence rule compares the last checkpoint with the one at 80% of the schedule
    tail = 0.8 * unique[-1]["epochs_trained"]
    idx.add(min(range(len(unique) - 1), key=lambda i: abs(unique[i]["epochs_trained"] - tail)))
    return [unique[i] for i in sorted(idx)]


def validation_loss(ckpt: Path, datamodule: dict[str, Any] | None, data: Sequence[str] | None) -> float | None:
    """Mean `val/loss` of the checkpoint on its data module's validation split (None: no data)."""
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.checkpoint import load_policy_module

    args = datamodule_args(datamodule)
    if data:
        args["paths"] = list(data)
    if not args.get("paths"):
        return None
    args.pop("collect_if_missing", None)
    args["num_workers"] = 0
    dm = RobomimicDataModule(**args)
    module = load_policy_module(ckpt)
    pl.seed_everything(0, verbose=False)  # diffusion's loss draws noise and timesteps
    trainer = pl.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False)
    out = trainer.validate(module, datamodule=dm, verbose=False)
    loss = out[0].get("val/loss") if out else None
    return None if loss is None else float(loss)


def datamodule_args(hparams: dict[str, Any] | None) -> dict[str, Any]:
    """A checkpoint's `datamodule_hyper_parameters` as RobomimicDataModule arguments: LightningCLI
    records its own `_class_path` / `_instantiator` there, which are not arguments."""
    return {k: v for k, v in (hparams or {}).items() if not str(k).startswith("_")}


def measure_point(ckpt: Path, meta: dict[str, Any], episodes: int, horizon: int, seed: int, workers: int,
                  data: Sequence[str] | None) -> dict[str, Any]:
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
    from guides_pl.evaluation.specs import PolicySpec, env_args_from_checkpoint

    t0 = time.perf_counter()
    val = validation_loss(ckpt, meta.get("datamodule"), data)
    t_val = time.perf_counter() - t0
    result = run_rollouts(PolicySpec(entry="checkpoint", checkpoint=str(ckpt)), env_args_from_checkpoint(ckpt),
                          RolloutConfig(n_episodes=episodes, horizon=horizon, seed=seed, n_workers=workers))
    s = result.summary()
    return {"checkpoint": str(ckpt), "epochs_trained": meta["epochs_trained"], "global_step": meta["global_step"],
            "val_loss": val, "successes": s["successes"], "episodes": s["episodes"], "success_rate": s["success_rate"],
            "ci95": s["success_ci95"], "errors": s["errors"], "rollout_wall_s": result.wall_time_s,
            "val_wall_s": t_val, "outcomes": {str(e.seed): int(e.success) for e in result.episodes}}


def convergence(ckpts: Sequence[str | Path], points: int | None = None, episodes: int = 20, horizon: int = 200,
                seed: int = SELECTION_SEED, workers: int = 1, data: Sequence[str] | None = None,
                allow_test_seeds: bool = False) -> dict[str, Any]:
    """Measure every selected checkpoint; returns the curve's record with the rule's verdict."""
    if in_test_range(seed, episodes) and not allow_test_seeds:
        raise ValueError(f"--seed {seed} with {episodes} episodes reaches the test range ({TEST_SEED} and up): a "
                         f"convergence curve chooses E, so it runs on selection episodes (e.g. --seed {SELECTION_SEED})")
    items = [{"path": Path(p), **_metadata(Path(p))} for p in ckpts]
    chosen = select_points(items, points)
    rows = [measure_point(it["path"], it, episodes, horizon, seed, workers, data) for it in chosen]
    return {"points": rows, "episodes": episodes, "horizon": horizon, "seed": seed,
            "checkpoints_available": len(items), "verdict": convergence_verdict(rows)}


def format_markdown(curve: dict[str, Any]) -> str:
    lines = ["| epochs trained | global step | success | Wilson 95% | validation loss |", "|---|---|---|---|---|"]
    for r in curve["points"]:
        lo, hi = r["ci95"]
        val = "n/a" if r["val_loss"] is None else f"{r['val_loss']:.4f}"
        err = f" ({r['errors']} errored)" if r["errors"] else ""
        lines.append(f"| {r['epochs_trained']} | {r['global_step']} | {r['successes']}/{r['episodes']}{err} "
                     f"({100 * r['success_rate']:.0f}%) | [{100 * lo:.0f}, {100 * hi:.0f}] | {val} |")
    lines += ["", f"{curve['episodes']} rollouts per point on episode seeds {curve['seed']}–"
                  f"{curve['seed'] + curve['episodes'] - 1}, horizon {curve['horizon']}; "
                  f"{len(curve['points'])} of {curve['checkpoints_available']} checkpoints."]
    if curve.get("verdict"):
        lines += ["", format_verdict(curve["verdict"])]
    return "\n".join(lines) + "\n"


def plot(curve: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from guides_pl.experiments.experiment_report import save_figure

    rows = curve["points"]
    xs = [r["epochs_trained"] for r in rows]
    ys = [100 * r["success_rate"] for r in rows]
    err = [[max(0.0, y - 100 * r["ci95"][0]) for y, r in zip(ys, rows, strict=True)],
           [max(0.0, 100 * r["ci95"][1] - y) for y, r in zip(ys, rows, strict=True)]]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8.0, 3.2))
    a1.errorbar(xs, ys, yerr=err, fmt="o-", capsize=4, color="#2a7ab9")
    a1.set_xlabel("epochs trained")
    a1.set_ylabel(f"success (%), {curve['episodes']} rollouts")
    a1.set_ylim(0, 100)
    vals = [(x, r["val_loss"]) for x, r in zip(xs, rows, strict=True) if r["val_loss"] is not None]
    if vals:
        a2.plot(*zip(*vals, strict=True), "o-", color="#777777")
    a2.set_xlabel("epochs trained")
    a2.set_ylabel("validation loss")
    return save_figure(fig, path)


def write(curve: dict[str, Any], out_prefix: str | Path) -> dict[str, Path]:
    from guides_pl.atomic import atomic_write_bytes
    from guides_pl.experiments.experiment_report import _clean

    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    return {"json": atomic_write_bytes(prefix.with_suffix(".json"), json.dumps(_clean(curve), indent=2).encode()),
            "markdown": atomic_write_bytes(prefix.with_suffix(".md"), format_markdown(curve).encode()),
            "png": plot(curve, prefix.with_suffix(".png"))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--run", help="folder of a training run's checkpoints (searched recursively)")
    src.add_argument("--ckpt", action="append", help="a checkpoint (repeat)")
    p.add_argument("--points", type=int, default=None, help="checkpoints to measure, spread over the schedule (default all)")
    p.add_argument("--episodes", type=int, default=20, help="rollouts per point")
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--seed", type=int, default=SELECTION_SEED,
                   help=f"episode i uses seed + i at every point (selection episodes; default {SELECTION_SEED})")
    p.add_argument("--allow-test-seeds", action="store_true", help="measure on the test range anyway (not for choosing E)")
    p.add_argument("--workers", type=int, default=1, help="rollout worker processes (0: in this process)")
    p.add_argument("--data", action="append", default=None, help="HDF5 for the validation loss (default: the run's)")
    p.add_argument("--out", default="convergence", help="output prefix (.json, .md, .png)")
    args = p.parse_args(argv)
    try:
        ckpts = find_checkpoints(args.run) if args.run else [Path(c) for c in args.ckpt]
        missing = [str(c) for c in ckpts if not Path(c).is_file()]
        if missing:
            raise ValueError(f"no such checkpoint: {', '.join(missing)}")
        curve = convergence(ckpts, args.points, args.episodes, args.horizon, args.seed, args.workers, args.data,
                            allow_test_seeds=args.allow_test_seeds)
    except ValueError as err:
        print(f"convergence: {err}", file=sys.stderr)
        return 2
    paths = write(curve, args.out)
    print(format_markdown(curve))
    print("written: " + ", ".join(str(x) for x in paths.values()))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
