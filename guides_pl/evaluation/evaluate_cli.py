"""`guides-pl evaluate`: roll checkpoints out in robosuite and report success rates.

    guides-pl evaluate --ckpt runs/lift/last.ckpt --episodes 50 --workers 2 --horizon 400 --out out/
    guides-pl evaluate --ckpt zoo:NAME --guidance GUIDES.ckpt --instructor INSTR.ckpt --out out/
    guides-pl evaluate --replay data/lift.hdf5 --episodes 4 --out out/     # env sanity check

Prints a table (task, episodes, success rate with Wilson 95% interval, mean length) and writes
`<out>/result.json` (summary + every episode) and `<out>/success.png`. With `--videos K`, the
first K episodes of each checkpoint are saved under `<out>/videos/<row>/`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from guides_pl.evaluation.specs import (
    MissingEnvMetadata,
    PolicySpec,
    env_args_from_checkpoint,
    env_args_from_dataset,
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guides-pl evaluate", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_argument_group("what to evaluate")
    src.add_argument("--ckpt", nargs="+", default=[], help="checkpoint path(s) or zoo:NAME; one table row each")
    src.add_argument("--replay", metavar="HDF5", help="replay this dataset's demos open-loop (env sanity check)")
    src.add_argument("--name", nargs="+", help="row names (default: task, or checkpoint file name when several)")
    src.add_argument("--policy-entry", default=None,
                     help="builder of the rollout policy, alias or module:function (default: checkpoint / guided)")
    src.add_argument("--n-action-steps", type=int, default=None, help="actions executed per chunk (default: all)")
    src.add_argument("--device", default="cpu", help="policy device: cpu, cuda, auto")
    g = p.add_argument_group("guidance (GUIDES)")
    g.add_argument("--guidance", metavar="CKPT", help="GUIDES fine-tune checkpoint (AEM + decoder) or zoo:NAME")
    g.add_argument("--instructor", metavar="CKPT", help="Instructor checkpoint or zoo:NAME")
    g.add_argument("--tau-sim", type=float, default=None, help="similarity-gate threshold (paper: 0.95)")
    g.add_argument("--reflector", metavar="CONFIG", help="Reflector config / checkpoint (enables reflection)")
    e = p.add_argument_group("environment")
    e.add_argument("--dataset", metavar="HDF5", help="take env_args from this dataset (overrides the checkpoint's)")
    e.add_argument("--env-args", metavar="JSON", help="env_args as JSON (overrides checkpoint and dataset)")
    e.add_argument("--env-name", help="run in this robosuite env instead (same kwargs)")
    r = p.add_argument_group("rollouts")
    r.add_argument("--episodes", type=int, default=50)
    r.add_argument("--workers", type=int, default=2, help="env worker subprocesses (0: in this process)")
    r.add_argument("--horizon", type=int, default=400)
    r.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    r.add_argument("--no-terminate-on-success", action="store_true")
    r.add_argument("--videos", type=int, default=0, metavar="K", help="record the first K episodes (mp4)")
    r.add_argument("--camera", default="agentview", help="video camera")
    r.add_argument("--video-size", type=int, default=128)
    r.add_argument("--timeout", type=float, default=None, help="seconds before a busy worker counts as hung")
    r.add_argument("--mujoco-gl", choices=("egl", "osmesa"), default=None)
    p.add_argument("--out", default="outputs/evaluate", help="output folder (result.json, success.png, videos/)")
    p.add_argument("--quiet", action="store_true", help="no per-episode progress lines")
    return p


def _env_args(args: argparse.Namespace, ckpt: str | None) -> dict[str, Any] | None:
    env_args: dict[str, Any] | None = None
    if args.env_args:
        env_args = json.loads(args.env_args)
    elif args.dataset:
        env_args = env_args_from_dataset(args.dataset)
    elif args.replay:
        env_args = env_args_from_dataset(args.replay)
    elif ckpt is not None:
        try:
            env_args = env_args_from_checkpoint(ckpt)
        except MissingEnvMetadata as err:
            print(f"guides-pl evaluate: {err}; its episodes are recorded as failures", file=sys.stderr)
            return None
    if env_args is not None and args.env_name:
        env_args = {**env_args, "env_name": args.env_name}
    return env_args


def _spec(args: argparse.Namespace, ckpt: str | None) -> PolicySpec:
    if args.replay:
        return PolicySpec("replay", options={"dataset": str(args.replay)})
    if args.guidance or args.instructor or args.reflector:
        from guides_pl.zoo.resolve import resolve_path

        options: dict[str, Any] = {"device": args.device}
        for key in ("guidance", "instructor", "reflector"):
            value = getattr(args, key)
            if value:
                options[key] = resolve_path(value) if key != "reflector" else value
        if args.tau_sim is not None:
            options["tau_sim"] = args.tau_sim
        if args.n_action_steps is not None:
            options["n_action_steps"] = args.n_action_steps
        return PolicySpec(args.policy_entry or "guided", ckpt, options)
    options = {"device": args.device}
    if args.n_action_steps is not None:
        options["n_action_steps"] = args.n_action_steps
    return PolicySpec(args.policy_entry or "checkpoint", ckpt, options)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.ckpt and not args.replay:
        print("guides-pl evaluate: give --ckpt (path or zoo:NAME) or --replay HDF5", file=sys.stderr)
        return 2
    if args.episodes < 1 or args.horizon < 1:
        print("guides-pl evaluate: --episodes and --horizon must be >= 1", file=sys.stderr)
        return 2
    from guides_pl.evaluation.report import format_details, format_table, plot_success, write_json
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
    from guides_pl.zoo.resolve import resolve_path

    sources: list[str | None] = list(args.ckpt) if args.ckpt else [None]
    names = list(args.name) if args.name else None
    if names is not None and len(names) != len(sources):
        print(f"guides-pl evaluate: {len(names)} --name for {len(sources)} checkpoints", file=sys.stderr)
        return 2
    out = Path(args.out)
    results = []
    for k, source in enumerate(sources):
        ckpt = None
        if source is not None:
            ckpt = resolve_path(source)
            if not Path(ckpt).is_file():
                print(f"guides-pl evaluate: checkpoint not found: {source}", file=sys.stderr)
                return 2
        env_args = _env_args(args, ckpt)
        row = names[k] if names else None
        video_row = row or (Path(ckpt).stem if ckpt else "replay")
        config = RolloutConfig(
            n_episodes=args.episodes, horizon=args.horizon, seed=args.seed, n_workers=args.workers,
            terminate_on_success=not args.no_terminate_on_success, video_episodes=args.videos,
            video_dir=str(out / "videos" / video_row), video_camera=args.camera, video_size=args.video_size,
            episode_timeout_s=args.timeout, mujoco_gl=args.mujoco_gl,
        )

        def progress(e: Any, n: int = args.episodes) -> None:
            if not args.quiet:
                print(f"  episode {e.index + 1}/{n} seed {e.seed}: {'success' if e.success else 'failure'} "
                      f"({e.reason}) in {e.length} steps", file=sys.stderr, flush=True)

        task = row or (Path(ckpt).stem if ckpt and len(sources) > 1 else None)
        result = run_rollouts(_spec(args, ckpt), env_args, config, task=task, on_result=progress)
        results.append(result)
    print(format_table(results))
    for r in results:
        print(format_details(r), file=sys.stderr)
    json_path = write_json(results, out / "result.json", extra={"argv": list(argv or sys.argv[1:])})
    png_path = plot_success(results, out / "success.png")
    print(f"wrote {json_path} and {png_path}", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
