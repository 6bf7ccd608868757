"""`guides-pl collect`: scripted-expert demos into a robomimic HDF5 file.

    guides-pl collect --task Lift --episodes 50 --out data/lift.hdf5
    guides-pl collect --task NutAssemblySquare --episodes 200 --out data/square.hdf5 \\
        --cameras agentview robot0_eye_in_hand --image-size 84 --workers 2

A collection with the same arguments and the same expert code as an earlier one is copied from
the collect cache instead of collected again (`guides_pl.envs.collect_cache`; `--no-cache` to
always collect).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

# robosuite renders each camera offscreen at image_size²; a frame per step per camera is stored:
# 512² x 3 bytes x 500 steps is 390 MB a demo already.
IMAGE_SIZE_RANGE = (4, 512)


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def cap_workers(requested: int, work: int, force: bool = False, cores: int | None = None) -> tuple[int, str | None]:
    """(workers to start, a note when fewer than `requested`): at most one per unit of `work`
    (episodes) and per usable core, unless `force`; each spawned worker holds its own simulator
    and renderer (about 0.4 GB)."""
    cores = usable_cores() if cores is None else cores
    if force or requested <= 1:
        return requested, None
    capped = max(1, min(requested, work, cores))
    if capped == requested:
        return requested, None
    why = [f"{work} episode{'s' * (work != 1)} to collect"] if work < requested else []
    why += [f"{cores} usable core{'s' * (cores != 1)}"] if cores < requested else []
    return capped, f"--workers {requested} capped to {capped} ({', '.join(why)}); --force-workers keeps {requested}"


def check_args(args: argparse.Namespace) -> str | None:
    """The first option out of range, as one line (None: all fine)."""
    lo, hi = IMAGE_SIZE_RANGE
    checks = [
        (args.episodes >= 1, f"--episodes {args.episodes}: must be >= 1"),
        (lo <= args.image_size <= hi, f"--image-size {args.image_size}: must be between {lo} and {hi} pixels"),
        (args.workers >= 1, f"--workers {args.workers}: must be >= 1"),
        (args.horizon is None or args.horizon >= 1, f"--horizon {args.horizon}: must be >= 1"),
        (0.0 <= args.valid_fraction < 1.0, f"--valid-fraction {args.valid_fraction}: must be in [0, 1)"),
        (0.0 <= args.variety < float("inf"), f"--variety {args.variety}: must be a number >= 0"),
    ]
    return next((msg for ok, msg in checks if not ok), None)


def build_parser() -> argparse.ArgumentParser:
    from guides_pl.envs.experts import EXPERTS

    p = argparse.ArgumentParser(prog="guides-pl collect", description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--task", required=True, choices=sorted(EXPERTS), help="robosuite env with a scripted expert")
    p.add_argument("--episodes", type=int, required=True, help="number of successful demos to write")
    p.add_argument("--out", required=True, help="output .hdf5 path (written atomically)")
    p.add_argument("--cameras", nargs="*", default=[], help="cameras to record as <camera>_image (space or comma separated)")
    p.add_argument("--image-size", type=int, default=84, help="camera image height = width")
    p.add_argument("--seed", type=int, default=0, help="run seed: same seed, same file content")
    p.add_argument("--workers", type=int, default=1,
                   help="parallel collection processes (at most one per episode and per usable core)")
    p.add_argument("--force-workers", action="store_true", help="start --workers processes even beyond those caps")
    p.add_argument("--horizon", type=int, default=None, help="step limit per attempt (default: the expert's)")
    p.add_argument("--valid-fraction", type=float, default=0.1, help="share of demos in mask/valid")
    p.add_argument("--variety", type=float, default=1.0, help="per-episode style variation of the expert (0: none)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--cache-dir", default=None,
                   help="collect cache (default: $GUIDES_PL_CACHE/collect or the user cache folder + /collect)")
    p.add_argument("--no-cache", action="store_true",
                   help="always collect; neither reuse nor store a cached file (same arguments, same code: same file)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    cameras = tuple(c for item in args.cameras for c in item.split(",") if c)
    bad = check_args(args)
    if bad:
        print(f"guides-pl collect: {bad}", file=sys.stderr)
        return 2
    args.workers, note = cap_workers(args.workers, args.episodes, args.force_workers)
    if note:
        print(f"guides-pl collect: {note}", file=sys.stderr)
    from guides_pl.envs.collect import collect
    from guides_pl.envs.collect_cache import cached_collect

    start = time.perf_counter()
    kwargs = _collect_kwargs(args, cameras)
    try:
        if args.no_cache:
            path, how = collect(**kwargs), "collected"
        else:
            path, how = cached_collect(**kwargs, cache_dir=args.cache_dir)
    except KeyboardInterrupt:
        print(f"guides-pl collect: interrupted; {args.out} was not written", file=sys.stderr)
        return 130
    except (RuntimeError, ValueError) as err:
        print(f"guides-pl collect: {err}", file=sys.stderr)
        return 1
    if how == "exists":
        print(f"{path} already holds these {args.episodes} {args.task} demos (same arguments and code): nothing collected")
    elif how == "cache":
        print(f"reused the cached collection of {args.episodes} {args.task} demos (same arguments and code): "
              f"copied to {path} in {time.perf_counter() - start:.0f} s, nothing collected")
    else:
        print(f"wrote {args.episodes} {args.task} demos to {path} in {time.perf_counter() - start:.0f} s")
    return 0


def _collect_kwargs(args: argparse.Namespace, cameras: tuple[str, ...]) -> dict[str, Any]:
    return dict(task=args.task, n_episodes=args.episodes, out_path=args.out, seed=args.seed, workers=args.workers,
                cameras=cameras, image_size=args.image_size, horizon=args.horizon,
                valid_fraction=args.valid_fraction, progress=not args.no_progress, variety=args.variety)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
