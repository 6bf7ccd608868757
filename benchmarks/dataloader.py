"""Samples/s of `RobomimicDataModule` vs robomimic's `SequenceDataset` on the same file and windows.

Both loaders read the same demos (the file's `mask/train` when present, else all), with the same
frame_stack / seq_length / padding, batch size, shuffling and worker count, in one process and
one run (timings drift ±20% between runs on shared machines).

The peer is built exactly as robomimic 0.3.0's `scripts/train.py` builds it (see
`robomimic_peer.py`): a `bc` config, `TrainUtils.load_data_for_training` → `dataset_factory`
(`SequenceDataset` with `get_pad_mask=False`, `hdf5_cache_mode="all"`, the default
`dataset_keys=("actions", "rewards", "dones")`), and train.py's `DataLoader(sampler=
trainset.get_dataset_sampler(), shuffle=True, drop_last=True)`. With images, its batches are also
passed through `ObsUtils.process_obs_dict` (uint8 HWC → float CHW in [0, 1], what robomimic's
`postprocess_batch_for_training` does), which our batches already are. Ours is built as
`guides-pl fit` builds it (`RobomimicDataModule(cache_mode="all")`, batches with pad_mask,
task strings and ids).

    python benchmarks/dataloader.py --data data/lift.hdf5 --frame-stack 10 --seq-length 1
    python benchmarks/dataloader.py --collect 50 --task Lift   # collect the file first
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _time_loader(make: Callable[[], Iterable], batches: int) -> tuple[float, float]:
    """(construction seconds, samples/s over `batches` batches after one warm-up batch)."""
    t0 = time.perf_counter()
    loader = make()
    setup_s = time.perf_counter() - t0
    it, done, samples = iter(loader), 0, 0
    next(it)
    t0 = time.perf_counter()
    while done < batches:
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            continue
        done += 1
        samples += len(batch["actions"])  # partial last batches count what they hold
    return setup_s, samples / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, help="robomimic HDF5 file")
    p.add_argument("--collect", type=int, default=0, help="collect this many episodes first (guides_pl.envs)")
    p.add_argument("--task", default="Lift")
    p.add_argument("--obs-keys", nargs="+", default=None, help="low-dim keys (default: schema defaults)")
    p.add_argument("--rgb-keys", nargs="*", default=[])
    p.add_argument("--frame-stack", type=int, default=10)
    p.add_argument("--seq-length", type=int, default=1)
    p.add_argument("--batch-size", type=int, default=100)
    p.add_argument("--batches", type=int, default=200)
    p.add_argument("--num-workers", type=int, default=0)
    p.add_argument("--rounds", type=int, default=2, help="alternate the two loaders this many times")
    p.add_argument("--quick", action="store_true", help="50 batches, 2 rounds")
    args = p.parse_args(argv)
    if args.quick:
        args.batches = 50

    import torch

    torch.set_num_threads(1)
    import h5py
    import robomimic.utils.obs_utils as ObsUtils
    from result_line import report
    from robomimic_peer import bc_transformer_config, train_loader
    from torch.utils.data import DataLoader

    from guides_pl.data import RobomimicDataModule, schema

    if args.collect:
        from guides_pl.envs.collect import collect

        args.data = Path(tempfile.mkdtemp()) / f"{args.task.lower()}.hdf5"
        cams = tuple(k[: -len(schema.IMAGE_SUFFIX)] for k in args.rgb_keys)
        collect(task=args.task, n_episodes=args.collect, out_path=args.data, seed=0, workers=1, cameras=cams)
    if args.data is None:
        p.error("give --data or --collect")
    low_dim = list(args.obs_keys or schema.DEFAULT_LOW_DIM_KEYS)
    with h5py.File(args.data, "r") as f:
        filter_key = schema.MASK_TRAIN if f"{schema.MASK_GROUP}/{schema.MASK_TRAIN}" in f else None
    window = dict(frame_stack=args.frame_stack, seq_length=args.seq_length, pad_frame_stack=True, pad_seq_length=True)

    def ours(uint8_images: bool = False) -> DataLoader:
        dm = RobomimicDataModule(
            str(args.data), obs_keys=low_dim, rgb_keys=list(args.rgb_keys), train_filter_key=filter_key,
            valid_filter_key=None, split_ratio=0.0, cache_mode="all", batch_size=args.batch_size,
            num_workers=args.num_workers, uint8_images=uint8_images, **window,
        )
        dm.setup("fit")
        return dm.train_dataloader()

    def theirs(process_obs: bool = True) -> Iterable:
        # seq_length enters as the config's train.seq_length (the BC-T config sets 1).
        config = bc_transformer_config(args.data, dict(context_length=args.frame_stack, embed_dim=64, num_layers=1,
                                                       num_heads=1), args.batch_size, low_dim, list(args.rgb_keys),
                                       filter_key=filter_key, num_workers=args.num_workers)
        with config.values_unlocked():
            config.train.seq_length = args.seq_length
        loader = train_loader(config)
        if not (args.rgb_keys and process_obs):
            return loader
        return (dict(b, obs=ObsUtils.process_obs_dict(b["obs"])) for b in _cycle(loader))

    # (name, loader factory); pairs compared: float images both sides, then uint8 both sides.
    pairs = [("guides_pl RobomimicDataModule", ours, "robomimic SequenceDataset" + (
        " + ObsUtils.process_obs_dict" if args.rgb_keys else ""), theirs)]
    if args.rgb_keys:
        pairs.append(("guides_pl, uint8_images=True (uint8 CHW)", lambda: ours(True),
                      "robomimic SequenceDataset, loader only (uint8 HWC)", lambda: theirs(False)))
    results: dict[str, list[tuple[float, float]]] = {}
    for _ in range(args.rounds):
        for name_a, make_a, name_b, make_b in pairs:
            results.setdefault(name_a, []).append(_time_loader(make_a, args.batches))
            results.setdefault(name_b, []).append(_time_loader(make_b, args.batches))

    print(f"file: {args.data}  keys: {low_dim + list(args.rgb_keys)}  frame_stack={args.frame_stack} "
          f"seq_length={args.seq_length} batch={args.batch_size} workers={args.num_workers} "
          f"batches/round={args.batches} rounds={args.rounds}")
    print("| loader | setup s (best) | samples/s (best) | samples/s (all rounds) |\n|---|---|---|---|")
    for name, runs in results.items():
        rounds = ", ".join(f"{r[1]:,.0f}" for r in runs)
        print(f"| {name} | {min(r[0] for r in runs):.2f} | {max(r[1] for r in runs):,.0f} | {rounds} |")
    for i, (name_a, _, name_b, _) in enumerate(pairs):
        best_a, best_b = max(r[1] for r in results[name_a]), max(r[1] for r in results[name_b])
        print(f"ratio {name_a} / {name_b}: {best_a / best_b:.1f}x  (goal >= 4x)")
        report(f"loader, BC-T windows (fs {args.frame_stack}), {'images' if args.rgb_keys else 'low-dim'}"
               f"{', uint8' if i else ''}, {args.num_workers} workers", f"{best_a:,.0f} samples/s",
               f"robomimic SequenceDataset {best_b:,.0f}", best_a / best_b, ">= 4x")
    return 0


def _cycle(loader: Iterable) -> Iterable:
    while True:
        yield from loader


if __name__ == "__main__":
    sys.exit(main())
