"""`guides-pl reflector calibrate`: the confidence threshold τ that makes the Reflector fire on a
given share of the Instructor's answers (guides_pl.reflector.calibrate).

    guides-pl reflector calibrate --instructor runs/instructor/final --data lift_labeled.hdf5 \\
        --rates 0.1 0.2 0.3 --out runs/reflector/tau.json
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guides-pl reflector", description="Tools for the Reflector.")
    sub = p.add_subparsers(dest="action", required=True)
    c = sub.add_parser("calibrate", help="τ for target trigger rates, from the Instructor's confidence on held-out frames.")
    c.add_argument("--instructor", required=True, help="saved Instructor (folder, archive or zoo:NAME)")
    c.add_argument("--data", required=True, nargs="+", help="labeled HDF5 file(s) (`guides-pl label` output)")
    c.add_argument("--rates", type=float, nargs="+", default=[0.1, 0.2, 0.3], help="target trigger rates in [0, 1]")
    c.add_argument("--tau", type=float, nargs="*", default=[], help="also report the trigger rate of these τ")
    c.add_argument("--split", choices=("valid", "all"), default="valid",
                   help="held-out demos (mask/valid, else the last 20%%) or every demo")
    c.add_argument("--camera", default="agentview", help="camera the rollout's Instructor sees; 'none' for text only")
    c.add_argument("--stride", type=int, default=1, help="every N-th labeled step")
    c.add_argument("--max-frames", type=int, default=None, help="at most N frames, evenly spaced")
    c.add_argument("--batch-size", type=int, default=16)
    c.add_argument("--device", default=None, help="torch device for the Instructor (default: its loader's)")
    c.add_argument("--out", default=None, help="write the result as JSON here")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    bad = [r for r in [*args.rates, *args.tau] if not 0.0 <= r <= 1.0]
    if bad:
        print(f"guides-pl reflector calibrate: error: --rates/--tau must lie in [0, 1], got {bad}", file=sys.stderr)
        return 2
    # checked before the Instructor loads: 0 gave a table of NaN and exit 0
    for flag, value in (("--batch-size", args.batch_size), ("--stride", args.stride), ("--max-frames", args.max_frames)):
        if value is not None and value < 1:
            print(f"guides-pl reflector calibrate: error: {flag} must be >= 1, got {value}", file=sys.stderr)
            return 2
    from guides_pl.atomic import atomic_write_bytes
    from guides_pl.instructor.inference import Instructor
    from guides_pl.reflector.calibrate import calibrate_tau, format_calibration, held_out_frames, score_frames

    camera = None if args.camera.lower() == "none" else args.camera
    try:
        frames = held_out_frames(args.data, split=args.split, camera=camera, stride=args.stride,
                                 max_frames=args.max_frames)
    except (ValueError, FileNotFoundError) as err:
        print(f"guides-pl reflector calibrate: error: {err}", file=sys.stderr)
        return 2
    instructor = Instructor.from_pretrained(args.instructor, device=args.device, cache_size=0)
    result = calibrate_tau(score_frames(instructor, frames, batch_size=args.batch_size), rates=args.rates,
                           taus=args.tau)
    result.update({"instructor": str(args.instructor), "data": [str(p) for p in args.data], "split": args.split,
                   "camera": camera, "stride": args.stride})
    print(format_calibration(result))
    if args.out:
        atomic_write_bytes(args.out, (json.dumps(result, indent=2) + "\n").encode())
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
