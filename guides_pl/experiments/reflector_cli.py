"""`guides-pl reflector calibrate`: the confidence threshold τ that makes the Reflector fire on a
given share of the Instructor's answers (guides_pl.reflector.calibrate); `guides-pl reflector
frames`: whether a retrieved example changes its answers on held-out frames (guides_pl.reflector.frames);
`guides-pl reflector batches`: episodes in successive batches on one growing log (guides_pl.experiments.reflector_batches).

    guides-pl reflector calibrate --instructor runs/instructor/final --data lift_labeled.hdf5 \\
        --rates 0.1 0.2 0.3 --out runs/reflector/tau.json
    guides-pl reflector frames --instructor runs/instructor/final --data lift_labeled.hdf5 --k 2
    guides-pl reflector batches --ckpt zoo:lift-bct-guides --instructor zoo:lift-instructor-tiny \\
        --store runs/reflector/log.sqlite --batches 3 --episodes-per-batch 5 --out runs/reflector/batches
"""

from __future__ import annotations

import argparse
import json
import os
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
    f = sub.add_parser("frames", help="On held-out frames: does a right / wrong / retrieved example change the answer?")
    f.add_argument("--instructor", required=True, help="saved Instructor (folder, archive or zoo:NAME)")
    f.add_argument("--data", required=True, nargs="+", help="labeled HDF5 file(s): examples from the training demos, "
                   "frames from the held-out ones")
    f.add_argument("--k", type=int, default=2, help="examples per re-prompt")
    f.add_argument("--camera", default="agentview", help="camera the Instructor sees; 'none' for text only")
    f.add_argument("--stride", type=int, default=1, help="every N-th labeled step")
    f.add_argument("--max-frames", type=int, default=None, help="at most N frames, evenly spaced")
    f.add_argument("--batch-size", type=int, default=16)
    f.add_argument("--embedder", choices=("minilm", "hashing"), default="minilm", help="the execution log's embedder")
    f.add_argument("--llm", choices=("template", "local"), default="template", help="diagnosis backend of the loop")
    f.add_argument("--llm-model", default=None, help="causal LM name or folder for --llm local")
    f.add_argument("--device", default=None, help="torch device for the Instructor")
    f.add_argument("--out", default=None, help="write the result as JSON here")
    b = sub.add_parser("batches", help="GUIDES + Reflector episodes in successive batches on one log; "
                                       "success per batch against the log's size.")
    b.add_argument("--ckpt", required=True, help="GUIDES checkpoint (path or zoo:NAME)")
    b.add_argument("--instructor", required=True, help="saved Instructor (folder, archive or zoo:NAME)")
    b.add_argument("--store", required=True, help="the execution log every batch reads and grows")
    b.add_argument("--batches", type=int, default=3)
    b.add_argument("--episodes-per-batch", type=int, default=5)
    b.add_argument("--horizon", type=int, default=200)
    b.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    b.add_argument("--workers", type=int, default=1, help="rollout worker processes (0: in this process)")
    b.add_argument("--gate", default="phi", help="the guided policy's query gate")
    b.add_argument("--tau-sim", type=float, default=None, help="the gate's similarity threshold (default: its own)")
    b.add_argument("--instructor-camera", default="agentview")
    b.add_argument("--reflector", default="{}", help="ReflectorConfig fields as inline JSON or a YAML/JSON file "
                   "(tau, k, max_records, trace, embedder, llm, ...); --store sets its store")
    b.add_argument("--out", required=True, help="folder for batches.json and batches.png (and trace.jsonl)")
    return p


def _batches(args: argparse.Namespace) -> int:
    from guides_pl.experiments.reflector_batches import run_batches
    from guides_pl.zoo.resolve import resolve_path

    try:
        if args.reflector.lstrip().startswith("{"):
            refl = json.loads(args.reflector)
        else:
            import yaml

            with open(args.reflector, encoding="utf-8") as fh:
                refl = yaml.safe_load(fh) or {}
            refl = refl.get("init_args", refl)
        if not isinstance(refl, dict):
            raise ValueError(f"--reflector {args.reflector}: a mapping of ReflectorConfig fields is needed")
        refl = {"trace": os.path.join(args.out, "trace.jsonl"), **refl, "store": args.store}
        guided = {"source": "instructor", "gate": args.gate, "seed": args.seed,
                  "instructor": {"checkpoint": resolve_path(args.instructor), "camera": args.instructor_camera}}
        if args.tau_sim is not None:
            guided["tau_sim"] = args.tau_sim

        def show(row: dict) -> None:
            print(f"batch {row['batch']}: {row['successes']}/{row['episodes']} successes; log "
                  f"{row['log_records_before']} -> {row['log_records_after']} records; triggered "
                  f"{row['triggered']:.0f} of {row['instructor_queries']:.0f} queries, changed {row['changed']:.0f}",
                  flush=True)

        summary = run_batches(resolve_path(args.ckpt), refl, guided, args.batches, args.episodes_per_batch,
                              args.horizon, seed=args.seed, n_workers=args.workers, out=args.out, on_batch=show)
    except (ValueError, FileNotFoundError, OSError) as err:
        print(f"guides-pl reflector batches: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {os.path.join(args.out, 'batches.json')} and {summary.get('plot')}")
    return 0


def _frames(args: argparse.Namespace) -> int:
    for flag, value in (("--k", args.k), ("--batch-size", args.batch_size), ("--stride", args.stride),
                        ("--max-frames", args.max_frames)):
        if value is not None and value < 1:
            print(f"guides-pl reflector frames: error: {flag} must be >= 1, got {value}", file=sys.stderr)
            return 2
    if args.llm == "local" and not args.llm_model:
        print("guides-pl reflector frames: error: --llm local needs --llm-model", file=sys.stderr)
        return 2
    from guides_pl.atomic import atomic_write_bytes
    from guides_pl.instructor.inference import Instructor
    from guides_pl.reflector.embed import HashingEmbedder, SentenceEncoder
    from guides_pl.reflector.frames import format_frames, measure_frames
    from guides_pl.reflector.llm import make_llm

    instructor = Instructor.from_pretrained(args.instructor, device=args.device, cache_size=0)
    try:
        result = measure_frames(instructor, args.data, k=args.k, camera=None if args.camera.lower() == "none" else args.camera,
                                stride=args.stride, max_frames=args.max_frames, batch_size=args.batch_size,
                                llm=make_llm(args.llm, model=args.llm_model),
                                embedder=SentenceEncoder() if args.embedder == "minilm" else HashingEmbedder())
    except (ValueError, FileNotFoundError) as err:
        print(f"guides-pl reflector frames: error: {err}", file=sys.stderr)
        return 2
    result.update({"instructor": str(args.instructor), "data": [str(p) for p in args.data], "embedder": args.embedder})
    print(format_frames(result))
    if args.out:
        atomic_write_bytes(args.out, (json.dumps(result, indent=2) + "\n").encode())
        print(f"wrote {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.action == "frames":
        return _frames(args)
    if args.action == "batches":
        return _batches(args)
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
