"""Training samples/s of our BC-Transformer vs robomimic 0.3's own training loop, same run.

Both train the same model config (robomimic's `TransformerGMMActorNetwork`: context, embed,
layers, heads, 5 GMM modes, AdamW) on the same HDF5 with the same windows (frame_stack =
context, seq_length 1) and batch size:

* ours: `guides_pl.data.RobomimicDataModule` + `BCTransformerModule` under a Lightning
  `Trainer` (what `guides-pl fit` runs), timed between two gradient steps by a callback;
* robomimic: `SequenceDataset` (`hdf5_cache_mode="all"`) + `DataLoader(shuffle=True)` +
  `TrainUtils.run_epoch` (→ `algo.train_on_batch`), as its `scripts/train.py` does.

The two loops run in one process in alternating short blocks (`interleaved_blocks`, order
ABBA ABBA ..., `interleave.py`), so both meet the same load: timed one after the other on a
shared machine, their ratio swung by 1000x either way. Reported: the median samples/s of each
side's blocks, the ratio of the medians and its spread within the pairs (goal ≥ 1.3×).

    python benchmarks/train_throughput.py --data data/lift.hdf5 --presets cpu --steps 20 --pairs 6
    python benchmarks/train_throughput.py --quick          # collects 5 Lift demos first
    python benchmarks/train_throughput.py --presets full --profile 2 --threads 1   # op tables
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
from interleave import summarize  # noqa: E402
from result_line import report  # noqa: E402

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
PRESETS = {
    "cpu": dict(context_length=10, embed_dim=64, num_layers=2, num_heads=4),
    "full": dict(context_length=10, embed_dim=512, num_layers=6, num_heads=8),
}
# option: (default, with --quick)
DEFAULTS = {"collect": (10, 5), "steps": (20, 5), "full_steps": (2, 1), "warmup": (3, 2), "pairs": (6, 4)}


def interleaved_blocks(data: Path, model_cfg: dict[str, Any], batch_size: int, warmup: int, block_steps: int,
                       pairs: int, device: str, compile: bool = False) -> tuple[list[dict[str, Any]], float]:
    """Our Lightning loop and robomimic's `run_epoch` in one process, timed in alternating blocks
    of `block_steps` gradient steps (`interleave.schedule(pairs)`: ours, robomimic, robomimic,
    ours, ...), after `warmup` untimed steps of each.

    Ours is the `Trainer` fit `guides-pl fit` runs; a callback, at the start of a batch that ends
    one of our blocks, runs robomimic's blocks due next (`TrainUtils.run_epoch(num_steps=
    block_steps)` on train.py's algo and loader, `robomimic_peer`) before our next block starts, so
    no block of ours holds robomimic's time. Our block = its steps from one batch start to the batch
    start after its last step (the next batch's fetch included, as in every step). Returns the
    record of timed blocks in the order they ran and the seconds of our first step (with `compile`
    the compilation happens there)."""
    import lightning.pytorch as pl
    import robomimic.utils.train_utils as TrainUtils
    from interleave import OURS, PEER, check_alternation, schedule
    from robomimic_peer import bc_transformer_config, make_algo, train_loader

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.gpt_fast import compile_gpt
    from guides_pl.policies.lightning_modules import BCTransformerModule

    if warmup < 1 or block_steps < 1:
        raise ValueError(f"warmup and block steps must be >= 1, got {warmup}, {block_steps}")
    config = bc_transformer_config(data, model_cfg, batch_size, LOW_DIM)
    algo = make_algo(config, device)
    rm_loader = train_loader(config)
    if len(rm_loader) == 0:  # run_epoch would raise a bare StopIteration
        raise ValueError(f"{data}: robomimic: no batch of {batch_size} from {len(rm_loader.dataset)} training windows")
    order, blocks, epochs = schedule(pairs), [], itertools.count(1)

    def robomimic_block(steps: int) -> dict[str, Any]:
        t0 = time.perf_counter()
        TrainUtils.run_epoch(model=algo, data_loader=rm_loader, epoch=next(epochs), num_steps=steps)
        # drop_last=True: every batch robomimic draws holds batch_size samples
        return {"side": PEER, "steps": steps, "samples": steps * batch_size, "start": t0,
                "seconds": time.perf_counter() - t0}

    class Interleaver(pl.Callback):
        def __init__(self) -> None:
            self.started, self.pos, self.held = 0, 0, 0  # batch starts seen, next in `order`, last batch's samples
            self.open: dict[str, Any] | None = None  # our block being timed
            self.t0, self.first_step_s = 0.0, float("nan")

        def on_fit_start(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
            if compile:
                compile_gpt(module.policy.net.nets["transformer"])

        def on_train_batch_start(self, trainer: pl.Trainer, module: pl.LightningModule, batch: Any,
                                 batch_idx: int) -> None:
            t = time.perf_counter()
            if self.started == 0:
                self.t0 = t
            elif self.started == 1:
                self.first_step_s = t - self.t0
            if self.open is not None:  # the step that just ended is the open block's
                self.open["steps"] += 1
                self.open["samples"] += self.held
                if self.open["steps"] == block_steps:
                    self.open["seconds"] = t - self.open["start"]
                    blocks.append(self.open)
                    self.open = None
            self.started += 1
            if self.started == warmup + 1:
                robomimic_block(warmup)  # robomimic's untimed warm-up, after ours
            if self.started > warmup and self.open is None:
                while self.pos < len(order) and order[self.pos] == PEER:
                    blocks.append(robomimic_block(block_steps))
                    self.pos += 1
                if self.pos < len(order):
                    self.pos += 1
                    self.open = {"side": OURS, "steps": 0, "samples": 0, "start": time.perf_counter()}
            self.held = batch_samples(batch)

    clock = Interleaver()
    # warm-up, our timed steps, and one more batch start to close our last block
    max_steps = warmup + pairs * block_steps + 1
    dm = RobomimicDataModule(str(data), obs_keys=LOW_DIM, frame_stack=model_cfg["context_length"], seq_length=1,
                             batch_size=batch_size)
    module = BCTransformerModule(config=model_cfg, epoch_every_n_steps=max_steps)
    trainer = pl.Trainer(max_steps=max_steps, accelerator=device, devices=1, logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         limit_val_batches=0, callbacks=[clock])
    trainer.fit(module, datamodule=dm)
    check_alternation(blocks, pairs)
    return blocks, clock.first_step_s


def _rate(x: float) -> str:
    """samples/s for the tables: 3 significant digits under 100 (a loaded machine gives 2 or 3)."""
    return f"{x:,.0f}" if x >= 100 else f"{x:.3g}"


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
    p.add_argument("--collect", type=int, help="demos to collect when --data is not given (10; quick 5)")
    p.add_argument("--presets", nargs="+", choices=sorted(PRESETS), default=["cpu", "full"])
    p.add_argument("--batch-size", type=int, default=100)
    p.add_argument("--steps", type=int, help="steps per timed block, cpu preset (20; quick 5)")
    p.add_argument("--full-steps", type=int, help="steps per timed block, full preset (2; quick 1)")
    p.add_argument("--warmup", type=int, help="untimed steps of each loop before the blocks (3; quick 2)")
    p.add_argument("--pairs", type=int, help="timed blocks of each loop, ABBA order (6; quick 4)")
    p.add_argument("--compile", action="store_true", help="also time ours with compile_gpt (torch.compile)")
    p.add_argument("--interleaved", type=int, default=0, metavar="STEPS",
                   help="also: robomimic's and our gradient steps interleaved one by one in one process")
    p.add_argument("--compile-ab", type=int, default=0, metavar="STEPS",
                   help="only: eager vs compile_gpt steps interleaved in one process, per preset")
    p.add_argument("--profile", type=int, default=0, metavar="STEPS",
                   help="only: torch.profiler tables of robomimic's and our steps, per preset")
    p.add_argument("--threads", type=int, default=2, help="torch threads on CPU (robomimic's train.py: 2)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--quick", action="store_true", help="the quick values of the options above")
    args = p.parse_args(argv)
    for k, (full, quick) in DEFAULTS.items():  # what is given on the command line wins over --quick
        if getattr(args, k) is None:
            setattr(args, k, quick if args.quick else full)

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
            runs = {"ours": interleaved_blocks(data, cfg, args.batch_size, args.warmup, steps, args.pairs, args.device)}
            if args.compile:
                runs["compiled"] = interleaved_blocks(data, cfg, args.batch_size, args.warmup, steps, args.pairs,
                                                      args.device, compile=True)
            print(f"\nBC-Transformer training throughput, preset {preset} {cfg}, batch {args.batch_size}, device "
                  f"{args.device}, torch threads {torch.get_num_threads()}; INTERLEAVED: {args.pairs} pairs of "
                  f"{steps}-step blocks, ours and robomimic's alternating (ABBA), {args.warmup} warm-up steps each "
                  "excluded")
            print("| loop | samples/s (median of blocks) | per block, in the order they ran | first step s |\n|---|---|---|---|")
            sums = {k: summarize(blocks) for k, (blocks, _) in runs.items()}
            names = {"ours": "guides-pl (Lightning)", "compiled": "guides-pl + compile_gpt"}
            for k, (_, first_s) in runs.items():
                print(f"| {names[k]} | {_rate(sums[k]['ours'])} | {', '.join(_rate(x) for x in sums[k]['ours_blocks'])} "
                      f"| {first_s:.1f} |")
                print(f"| robomimic 0.3 run_epoch (beside {names[k]}) | {_rate(sums[k]['peer'])} | "
                      f"{', '.join(_rate(x) for x in sums[k]['peer_blocks'])} | |")
            r = sums["ours"]
            print(f"ratio of medians ours/robomimic: {r['ratio']:.2f}x; within pairs {r['ratio_min']:.2f}x to "
                  f"{r['ratio_max']:.2f}x (goal >= 1.3x)")
            report(f"training, BC-T {preset} preset, interleaved ({args.pairs} pairs x {steps} steps; pairs "
                   f"{r['ratio_min']:.2f}-{r['ratio_max']:.2f}x)", f"{_rate(r['ours'])} samples/s",
                   f"robomimic run_epoch {_rate(r['peer'])}", r["ratio"], ">= 1.3x")
            if args.interleaved:
                r = interleaved(data, cfg, args.batch_size, args.interleaved)
                ours_sps, rm_sps = r["ours_samples_per_s"], r["robomimic_samples_per_s"]
                print(f"steps interleaved one by one (the loops left out), {args.interleaved} steps each: robomimic "
                      f"{r['robomimic']:.2f} s/step, ours {r['ours']:.2f} s/step: ratio {ours_sps / rm_sps:.2f}x in "
                      "samples/s (goal >= 1.3x)")
                report(f"training, BC-T {preset} preset, steps interleaved", f"{ours_sps:.1f} samples/s",
                       f"robomimic train_on_batch {rm_sps:.1f}", ours_sps / rm_sps, ">= 1.3x")
            if args.compile:
                # each against the robomimic blocks beside it: a ratio of ratios, not two moments of the load
                speedup = sums["compiled"]["ratio"] / sums["ours"]["ratio"]
                compile_s = runs["compiled"][1] - runs["ours"][1]
                gain = args.batch_size / sums["ours"]["ours"] * (1 - 1 / speedup)  # seconds saved per step
                print(f"compile_gpt: {speedup:.2f}x eager per step (each against its robomimic blocks); compile "
                      f"time ~{compile_s:.0f} s (first step, compiled minus eager); pays back after "
                      + (f"{compile_s / gain:.0f} steps" if gain > 0 else "never (no per-step gain)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
