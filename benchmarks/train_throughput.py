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
LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
PRESETS = {
    "cpu": dict(context_length=10, embed_dim=64, num_layers=2, num_heads=4),
    "full": dict(context_length=10, embed_dim=512, num_layers=6, num_heads=8),
}


def time_ours(data: Path, model_cfg: dict[str, Any], batch_size: int, warmup: int, steps: int, device: str) -> float:
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.modeling_bc_transformer import BCTransformerModule

    class Clock(pl.Callback):
        t0 = t1 = 0.0

        def on_train_batch_start(self, trainer: pl.Trainer, *_: Any) -> None:
            if trainer.global_step == warmup:
                self.t0 = time.perf_counter()

        def on_train_batch_end(self, trainer: pl.Trainer, *_: Any) -> None:
            if trainer.global_step == warmup + steps:
                self.t1 = time.perf_counter()

    clock = Clock()
    dm = RobomimicDataModule(str(data), obs_keys=LOW_DIM, frame_stack=model_cfg["context_length"], seq_length=1,
                             batch_size=batch_size)
    module = BCTransformerModule(config=model_cfg, epoch_every_n_steps=warmup + steps)
    trainer = pl.Trainer(max_steps=warmup + steps, accelerator=device, devices=1, logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         limit_val_batches=0, callbacks=[clock])
    trainer.fit(module, datamodule=dm)
    return steps * batch_size / (clock.t1 - clock.t0)


def time_robomimic(data: Path, model_cfg: dict[str, Any], batch_size: int, warmup: int, steps: int, device: str) -> float:
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    import robomimic.utils.train_utils as TrainUtils
    import torch
    from robomimic.algo import algo_factory
    from robomimic.config import config_factory
    from torch.utils.data import DataLoader

    config = config_factory("bc")
    with config.values_unlocked():
        config.train.data = str(data)
        config.train.hdf5_cache_mode = "all"
        config.train.hdf5_filter_key = "train"
        config.train.batch_size = batch_size
        config.train.frame_stack = model_cfg["context_length"]
        config.train.seq_length = 1
        config.algo.transformer.enabled = True
        config.algo.gmm.enabled = True
        config.algo.gmm.num_modes = 5
        config.algo.transformer.context_length = model_cfg["context_length"]
        config.algo.transformer.embed_dim = model_cfg["embed_dim"]
        config.algo.transformer.num_layers = model_cfg["num_layers"]
        config.algo.transformer.num_heads = model_cfg["num_heads"]
        config.algo.optim_params.policy.optimizer_type = "adamw"
        config.algo.optim_params.policy.regularization.L2 = 0.01
        config.observation.modalities.obs.low_dim = list(LOW_DIM)
    ObsUtils.initialize_obs_utils_with_config(config)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=str(data), all_obs_keys=config.all_obs_keys)
    model = algo_factory(config.algo_name, config, obs_key_shapes=shape_meta["all_shapes"],
                         ac_dim=shape_meta["ac_dim"], device=torch.device(device))
    trainset, _ = TrainUtils.load_data_for_training(config, obs_keys=shape_meta["all_obs_keys"])
    loader = DataLoader(trainset, batch_size=batch_size, shuffle=True, num_workers=0, drop_last=True)
    TrainUtils.run_epoch(model=model, data_loader=loader, epoch=1, num_steps=warmup)
    t0 = time.perf_counter()
    TrainUtils.run_epoch(model=model, data_loader=loader, epoch=2, num_steps=steps)
    return steps * batch_size / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, help="robomimic HDF5 (low-dim Lift); default: collect --collect demos")
    p.add_argument("--collect", type=int, default=10, help="demos to collect when --data is not given")
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    p.add_argument("--batch-size", type=int, default=100)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--device", default="cpu")
    p.add_argument("--quick", action="store_true", help="5 demos, 30 steps, 1 round")
    args = p.parse_args(argv)
    if args.quick:
        args.collect, args.steps, args.rounds = 5, 30, 1

    import torch

    if args.device == "cpu":
        torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            from guides_pl.envs.collect import collect

            data = collect(task="Lift", n_episodes=args.collect, out_path=Path(tmp) / "lift.hdf5", seed=0,
                           workers=1, progress=False)
        cfg = PRESETS[args.preset]
        ours, theirs = [], []
        for _ in range(args.rounds):
            theirs.append(time_robomimic(data, cfg, args.batch_size, args.warmup, args.steps, args.device))
            ours.append(time_ours(data, cfg, args.batch_size, args.warmup, args.steps, args.device))
    o, t = statistics.median(ours), statistics.median(theirs)
    print(f"\nBC-Transformer training throughput, preset {args.preset} {cfg}, batch {args.batch_size}, "
          f"{args.steps} steps x {args.rounds} rounds, device {args.device}, torch threads {torch.get_num_threads()}")
    print("| loop | samples/s (median) | rounds |\n|---|---|---|")
    print(f"| guides-pl (Lightning) | {o:.0f} | {', '.join(f'{x:.0f}' for x in ours)} |")
    print(f"| robomimic 0.3 run_epoch | {t:.0f} | {', '.join(f'{x:.0f}' for x in theirs)} |")
    print(f"ratio ours/robomimic: {o / t:.2f}x (goal >= 1.3x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
