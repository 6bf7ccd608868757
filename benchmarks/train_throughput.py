"""Training samples/s of our BC-Transformer vs robomimic 0.3's own training loop, same run.

Both train the same model config (robomimic's `TransformerGMMActorNetwork`: context, embed,
layers, heads, 5 GMM modes, AdamW) on the same HDF5 with the same windows (frame_stack =
context, seq_length 1) and batch size:

* ours: `guides_pl.data.RobomimicDataModule` + `BCTransformerModule` under a Lightning
  `Trainer` (what `guides-pl fit` runs), timed between two gradient steps by a callback;
* robomimic: `SequenceDataset` (`hdf5_cache_mode="all"`) + `DataLoader(shuffle=True)` +
  `TrainUtils.run_epoch` (→ `algo.train_on_batch`), as its `scripts/train.py` does.

Rounds alternate between the two (timings drift ±20% on shared machines); the median of each
is reported with the ratio (goal ≥ 1.3×).

    python benchmarks/train_throughput.py --data data/lift.hdf5 --preset cpu --steps 100
    python benchmarks/train_throughput.py --quick          # collects 5 Lift demos first
    python benchmarks/train_throughput.py --presets full --profile 2 --threads 1   # op tables
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
from result_line import report  # noqa: E402

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
PRESETS = {
    "cpu": dict(context_length=10, embed_dim=64, num_layers=2, num_heads=4),
    "full": dict(context_length=10, embed_dim=512, num_layers=6, num_heads=8),
}


def time_ours(data: Path, model_cfg: dict[str, Any], batch_size: int, warmup: int, steps: int, device: str,
              compile: bool = False) -> tuple[float, float]:
    """(samples/s over `steps` steps after `warmup`, seconds of the first step: with `compile` the
    compilation happens there)."""
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.gpt_fast import compile_gpt
    from guides_pl.policies.lightning_modules import BCTransformerModule

    class Clock(pl.Callback):
        def __init__(self) -> None:
            self.starts: list[float] = []

        def on_fit_start(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
            if compile:
                compile_gpt(module.policy.net.nets["transformer"])

        def on_train_batch_start(self, trainer: pl.Trainer, *_: Any) -> None:
            self.starts.append(time.perf_counter())

        def on_train_batch_end(self, trainer: pl.Trainer, *_: Any) -> None:
            if trainer.global_step == warmup + steps:
                self.starts.append(time.perf_counter())

    clock = Clock()
    dm = RobomimicDataModule(str(data), obs_keys=LOW_DIM, frame_stack=model_cfg["context_length"], seq_length=1,
                             batch_size=batch_size)
    module = BCTransformerModule(config=model_cfg, epoch_every_n_steps=warmup + steps)
    trainer = pl.Trainer(max_steps=warmup + steps, accelerator=device, devices=1, logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         limit_val_batches=0, callbacks=[clock])
    trainer.fit(module, datamodule=dm)
    t = clock.starts
    return steps * batch_size / (t[warmup + steps] - t[warmup]), t[1] - t[0]


def time_robomimic(data: Path, model_cfg: dict[str, Any], batch_size: int, warmup: int, steps: int,
                   device: str) -> float:
    """robomimic's loop as `scripts/train.py` runs it (`robomimic_peer`): `run_epoch` for
    `warmup` steps, then timed for `steps`."""
    import robomimic.utils.train_utils as TrainUtils
    from robomimic_peer import bc_transformer_config, make_algo, train_loader

    config = bc_transformer_config(data, model_cfg, batch_size, LOW_DIM)
    model = make_algo(config, device)
    loader = train_loader(config)
    if len(loader) == 0:  # run_epoch would raise a bare StopIteration
        raise ValueError(f"{data}: robomimic: no batch of {batch_size} from {len(loader.dataset)} training windows")
    TrainUtils.run_epoch(model=model, data_loader=loader, epoch=1, num_steps=warmup)
    t0 = time.perf_counter()
    TrainUtils.run_epoch(model=model, data_loader=loader, epoch=2, num_steps=steps)
    return steps * batch_size / (time.perf_counter() - t0)


def _both_trainers(data: Path, model_cfg: dict[str, Any], batch_size: int) -> tuple[Any, Any, Any, Any, Any]:
    """(robomimic algo, its train loader, our policy in train mode, our optimizer, our train
    loader) on the same file and model config, each built as its own training script builds it."""
    from robomimic_peer import bc_transformer_config, make_algo, train_loader

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.lightning_modules import BCTransformerModule

    config = bc_transformer_config(data, model_cfg, batch_size, LOW_DIM)
    algo = make_algo(config)
    algo.set_train()
    dm = RobomimicDataModule(str(data), obs_keys=LOW_DIM, frame_stack=model_cfg["context_length"], seq_length=1,
                             batch_size=batch_size)
    dm.setup("fit")
    module = BCTransformerModule(config=model_cfg)
    policy = module.build(dm.shape_meta, dm.stats).train()
    opt = module.configure_optimizers()
    opt = opt["optimizer"] if isinstance(opt, dict) else opt
    return algo, train_loader(config), policy, opt, dm.train_dataloader()


def _cycle(loader: Any, what: str = "loader") -> Any:
    """The loader's batches, epoch after epoch. A loader with no batch (a file with fewer training
    windows than one batch: robomimic's `drop_last=True` loader) is an error, not an endless loop."""
    while True:
        n = 0
        for batch in loader:
            n += 1
            yield batch
        if n == 0:
            raise ValueError(f"{what}: no batch of {loader.batch_size} from {len(loader.dataset)} training windows "
                             "(give a larger file or a smaller --batch-size)")


def batch_samples(batch: dict[str, Any]) -> int:
    """Samples in a batch (its first action dimension): a pass's last batch of our plain loader is
    partial (robomimic's drops it), so a step is not always `batch_size` samples."""
    return int(batch["actions"].shape[0])


def interleaved(data: Path, model_cfg: dict[str, Any], batch_size: int, steps: int) -> dict[str, float]:
    """Gradient steps of robomimic's algo and of ours interleaved one by one in one process (load
    hits both alike): robomimic = next batch of train.py's loader, `process_batch_for_training`,
    `postprocess_batch_for_training`, `train_on_batch` (run_epoch's body); ours = next batch of
    our loader, `training_step`'s `compute_loss`, backward, the module's `configure_optimizers`
    AdamW step (Lightning's loop around it left out). Returns the median seconds per step of each
    and the samples per second of each (samples each step really held / its time, median)."""
    algo, rm_loader, policy, opt, ours_loader = _both_trainers(data, model_cfg, batch_size)
    # Cycled: a small file's loader (drop_last) holds fewer batches than the steps asked for.
    rm_batches, ours_batches = _cycle(rm_loader, f"{data}: robomimic"), _cycle(ours_loader, f"{data}: guides-pl")
    times: dict[str, list[float]] = {"robomimic": [], "ours": []}
    rates: dict[str, list[float]] = {"robomimic": [], "ours": []}
    for i in range(steps + 1):
        rm_batch, ours_batch = next(rm_batches), next(ours_batches)
        t0 = time.perf_counter()
        b = algo.postprocess_batch_for_training(algo.process_batch_for_training(rm_batch),
                                                obs_normalization_stats=None)
        algo.train_on_batch(b, epoch=1, validate=False)
        t1 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        policy.compute_loss(ours_batch)["loss"].backward()
        opt.step()
        t2 = time.perf_counter()
        if i:  # the first step of each warms up
            for k, secs, batch in (("robomimic", t1 - t0, rm_batch), ("ours", t2 - t1, ours_batch)):
                times[k].append(secs)
                rates[k].append(batch_samples(batch) / secs)
    out = {k: statistics.median(v) for k, v in times.items()}
    out.update({f"{k}_samples_per_s": statistics.median(v) for k, v in rates.items()})
    return out


def profile_steps(data: Path, model_cfg: dict[str, Any], batch_size: int, steps: int, rows: int = 15) -> None:
    """torch.profiler tables (self CPU time per op) of `steps` gradient steps of robomimic's
    `train_on_batch` and of ours (as in :func:`interleaved`), after one warm-up step each."""
    from torch.profiler import ProfilerActivity, profile

    algo, rm_loader, policy, opt, ours_loader = _both_trainers(data, model_cfg, batch_size)
    rm_batches, ours_batches = _cycle(rm_loader), _cycle(ours_loader)

    def robomimic_step() -> None:
        b = algo.postprocess_batch_for_training(algo.process_batch_for_training(next(rm_batches)),
                                                obs_normalization_stats=None)
        algo.train_on_batch(b, epoch=1, validate=False)

    def our_step() -> None:
        opt.zero_grad(set_to_none=True)
        policy.compute_loss(next(ours_batches))["loss"].backward()
        opt.step()

    for name, step in (("robomimic train_on_batch", robomimic_step), ("guides-pl step", our_step)):
        step()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(steps):
                step()
        print(f"\n{name}, {steps} steps:")
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows))


def compile_ab(data: Path, model_cfg: dict[str, Any], batch_size: int, steps: int) -> dict[str, float]:
    """Eager vs `compile_gpt` training steps of our policy in one process, interleaved step by step
    (same batches, same optimizer), so machine load hits both alike. Returns compile seconds (first
    compiled step minus an eager step) and the median eager / compiled step seconds."""
    import copy

    import torch

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.gpt_fast import compile_gpt
    from guides_pl.policies.lightning_modules import BCTransformerModule

    dm = RobomimicDataModule(str(data), obs_keys=LOW_DIM, frame_stack=model_cfg["context_length"], seq_length=1,
                             batch_size=batch_size)
    dm.setup("fit")
    module = BCTransformerModule(config=model_cfg)
    eager = module.build(dm.shape_meta, dm.stats).train()
    compiled = copy.deepcopy(eager)
    compile_gpt(compiled.net.nets["transformer"])
    opts = {id(p): torch.optim.AdamW(p.parameters(), lr=1e-4, weight_decay=0.01, fused=True) for p in (eager, compiled)}
    batches = iter(dm.train_dataloader())

    def step(policy: Any, batch: dict[str, Any]) -> float:
        t0 = time.perf_counter()
        opt = opts[id(policy)]
        opt.zero_grad(set_to_none=True)
        policy.compute_loss(batch)["loss"].backward()
        opt.step()
        return time.perf_counter() - t0

    times: dict[str, list[float]] = {"eager": [], "compiled": []}
    for _ in range(steps + 1):
        batch = next(batches)
        times["eager"].append(step(eager, batch))
        times["compiled"].append(step(compiled, batch))
    e, c = statistics.median(times["eager"][1:]), statistics.median(times["compiled"][1:])
    return {"compile_s": times["compiled"][0] - times["eager"][0], "eager_step_s": e, "compiled_step_s": c}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, help="robomimic HDF5 (low-dim Lift); default: collect --collect demos")
    p.add_argument("--collect", type=int, default=10, help="demos to collect when --data is not given")
    p.add_argument("--presets", nargs="+", choices=sorted(PRESETS), default=["cpu", "full"])
    p.add_argument("--batch-size", type=int, default=100)
    p.add_argument("--steps", type=int, default=100, help="timed steps, cpu preset")
    p.add_argument("--full-steps", type=int, default=20, help="timed steps, full preset")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--compile", action="store_true", help="also time ours with compile_gpt (torch.compile)")
    p.add_argument("--interleaved", type=int, default=0, metavar="STEPS",
                   help="also: robomimic's and our gradient steps interleaved one by one in one process")
    p.add_argument("--compile-ab", type=int, default=0, metavar="STEPS",
                   help="only: eager vs compile_gpt steps interleaved in one process, per preset")
    p.add_argument("--profile", type=int, default=0, metavar="STEPS",
                   help="only: torch.profiler tables of robomimic's and our steps, per preset")
    p.add_argument("--threads", type=int, default=2, help="torch threads on CPU (robomimic's train.py: 2)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--quick", action="store_true", help="5 demos, 30 (full: 5) steps, 1 round")
    args = p.parse_args(argv)
    if args.quick:
        args.collect, args.steps, args.full_steps, args.rounds = 5, 30, 5, 1

    import torch

    if args.device == "cpu":
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            from guides_pl.envs.collect import collect

            data = collect(task="Lift", n_episodes=args.collect, out_path=Path(tmp) / "lift.hdf5", seed=0,
                           workers=1, progress=False)
        for preset in args.presets if args.profile else ():
            profile_steps(data, PRESETS[preset], args.batch_size, args.profile)
        for preset in args.presets if args.compile_ab else ():
            r = compile_ab(data, PRESETS[preset], args.batch_size, args.compile_ab)
            print(f"compile_gpt A/B, preset {preset}, {args.compile_ab} interleaved steps: compile "
                  f"{r['compile_s']:.0f} s, step eager {r['eager_step_s']:.2f} s vs compiled "
                  f"{r['compiled_step_s']:.2f} s ({r['eager_step_s'] / r['compiled_step_s']:.2f}x); pays back after "
                  f"{r['compile_s'] / max(1e-9, r['eager_step_s'] - r['compiled_step_s']):.0f} steps")
        for preset in args.presets if not (args.compile_ab or args.profile) else ():
            cfg = PRESETS[preset]
            steps = args.full_steps if preset == "full" else args.steps
            runs: dict[str, list[float]] = {"ours": [], "robomimic": [], "compiled": []}
            first: dict[str, list[float]] = {"ours": [], "compiled": []}
            for _ in range(args.rounds):
                runs["robomimic"].append(time_robomimic(data, cfg, args.batch_size, args.warmup, steps, args.device))
                sps, first_s = time_ours(data, cfg, args.batch_size, args.warmup, steps, args.device)
                runs["ours"].append(sps)
                first["ours"].append(first_s)
                if args.compile:
                    sps, first_s = time_ours(data, cfg, args.batch_size, args.warmup, steps, args.device, compile=True)
                    runs["compiled"].append(sps)
                    first["compiled"].append(first_s)
            med = {k: statistics.median(v) for k, v in runs.items() if v}
            print(f"\nBC-Transformer training throughput, preset {preset} {cfg}, batch {args.batch_size}, "
                  f"{steps} steps x {args.rounds} rounds, device {args.device}, torch threads "
                  f"{torch.get_num_threads()}")
            print("| loop | samples/s (median) | rounds | first step s |\n|---|---|---|---|")
            names = {"ours": "guides-pl (Lightning)", "compiled": "guides-pl + compile_gpt",
                     "robomimic": "robomimic 0.3 run_epoch"}
            for k in med:
                fs = ", ".join(f"{x:.1f}" for x in first.get(k, []))
                print(f"| {names[k]} | {med[k]:.0f} | {', '.join(f'{x:.0f}' for x in runs[k])} | {fs} |")
            ratio = med["ours"] / med["robomimic"]
            print(f"ratio ours/robomimic: {ratio:.2f}x (goal >= 1.3x)")
            if args.interleaved:
                r = interleaved(data, cfg, args.batch_size, args.interleaved)
                ours_sps, rm_sps = r["ours_samples_per_s"], r["robomimic_samples_per_s"]
                ratio = ours_sps / rm_sps
                print(f"interleaved, {args.interleaved} steps each: robomimic {r['robomimic']:.2f} s/step, ours "
                      f"{r['ours']:.2f} s/step: ratio {ratio:.2f}x in samples/s (goal >= 1.3x)")
                report(f"training, BC-T {preset} preset, steps interleaved", f"{ours_sps:.1f} samples/s",
                       f"robomimic train_on_batch {rm_sps:.1f}", ratio, ">= 1.3x")
            else:
                report(f"training, BC-T {preset} preset", f"{med['ours']:.0f} samples/s",
                       f"robomimic run_epoch {med['robomimic']:.0f}", ratio, ">= 1.3x")
            if args.compile:
                step_eager = args.batch_size / med["ours"]
                step_comp = args.batch_size / med["compiled"]
                compile_s = statistics.median(first["compiled"]) - statistics.median(first["ours"])
                gain = step_eager - step_comp
                print(f"compile_gpt: {med['compiled'] / med['ours']:.2f}x eager per step; compile time "
                      f"~{compile_s:.0f} s (first step, compiled minus eager); pays back after "
                      + (f"{compile_s / gain:.0f} steps" if gain > 0 else "never (no per-step gain)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
