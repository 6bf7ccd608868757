"""`guides-pl evaluate`: roll checkpoints out in robosuite and report success rates.

    guides-pl evaluate --ckpt runs/lift/last.ckpt --episodes 50 --workers 2 --horizon 400 --out out/
    guides-pl evaluate --ckpt guides.ckpt --instructor INSTRUCTOR --tau-sim 0.95 --out out/
    guides-pl evaluate --replay data/lift.hdf5 --episodes 4 --out out/     # env sanity check

Prints a table (task, episodes, success rate with Wilson 95% interval, mean length) and writes
`<out>/result.json` (summary + every episode) and `<out>/success.png`. With `--videos K`, the
first K episodes of each checkpoint are saved under `<out>/videos/<row>/`.
"""

from __future__ import annotations

import argparse
import contextlib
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
    g = p.add_argument_group("guidance (GUIDES checkpoints, i.e. guides_pl.kind == 'guidance')")
    g.add_argument("--guidance", choices=("instructor", "oracle", "random", "fixed", "none"), default=None,
                   help="instruction source of a GUIDES checkpoint (default: instructor)")
    g.add_argument("--instructor", metavar="CKPT", help="Instructor checkpoint folder/archive, zoo:NAME, or 'zero-shot'")
    g.add_argument("--instructor-camera", default="agentview", help="camera the Instructor sees")
    g.add_argument("--labels", nargs="+", metavar="HDF5", help="labeled demos (oracle source; random source's vocabulary)")
    g.add_argument("--instruction", help="the text of the 'fixed' source")
    g.add_argument("--tau-sim", type=float, default=None, help="similarity-gate threshold τ_sim (paper: 0.95)")
    g.add_argument("--gate-reference", choices=["previous", "last_query"], default=None,
                   help="compare each frame with the previous one (paper) or with the last queried one")
    g.add_argument("--gate", choices=("auto", "phi", "clip"), default=None, help="similarity-gate features")
    g.add_argument("--reflector", metavar="JSON", help="Reflector options: a configs/reflector/*.yaml file, an execution-log path, or inline JSON")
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


def _check_loadable(ckpt: str) -> None:
    """Fail before any rollout (and before anything is written) on a checkpoint that cannot be
    loaded: the file is read by the one weights-only reader, a base policy is built."""
    from guides_pl.evaluation.specs import read_checkpoint_metadata
    from guides_pl.policies.checkpoint_io import CheckpointError

    meta = read_checkpoint_metadata(ckpt)
    if meta.get("kind") == "guidance":
        missing = [k for k in ("base", "schedule") if k not in meta]
        if missing:
            raise CheckpointError(ckpt, f"guidance checkpoint lacks field(s) {['guides_pl.' + k for k in missing]}")
        return
    import contextlib
    import sys

    from guides_pl.policies.checkpoint import load_policy_module

    # robomimic prints while it builds a network ("Created GPT_Backbone ..."): stdout is the table's
    with contextlib.redirect_stdout(sys.stderr):
        load_policy_module(ckpt)


def _guided_options(args: argparse.Namespace) -> dict[str, Any]:
    from guides_pl.zoo.resolve import resolve_path

    options: dict[str, Any] = {"source": args.guidance or "instructor"}
    if args.instructor == "zero-shot":
        options["instructor"] = {"zero_shot": True, "camera": args.instructor_camera}
    elif args.instructor:
        options["instructor"] = {"checkpoint": resolve_path(args.instructor), "camera": args.instructor_camera}
    if args.labels:
        options["dataset"] = list(args.labels)
    if args.instruction:
        options["instruction"] = args.instruction
    if args.tau_sim is not None:
        options["tau_sim"] = args.tau_sim
    if args.gate:
        options["gate"] = args.gate
    if args.gate_reference:
        options["gate_reference"] = args.gate_reference
    options["seed"] = args.seed
    if args.reflector:
        # a YAML/JSON file (configs/reflector/*.yaml), an execution-log path, or inline JSON
        is_inline = args.reflector.lstrip().startswith("{")
        options["reflector"] = json.loads(args.reflector) if is_inline else args.reflector
    return options


def _spec(args: argparse.Namespace, ckpt: str | None) -> PolicySpec:
    """The rollout policy for one row: demo replay, a GUIDES checkpoint, or a base policy."""
    import inspect

    from guides_pl.evaluation.specs import read_checkpoint_metadata, resolve_entry

    if args.replay:
        return PolicySpec("replay", options={"dataset": str(args.replay)})
    kind = read_checkpoint_metadata(ckpt).get("kind") if ckpt else None
    guided = kind == "guidance"
    if not guided and (args.guidance or args.instructor or args.reflector):
        raise ValueError(f"{ckpt}: --guidance/--instructor/--reflector need a GUIDES checkpoint "
                         f"(guides_pl.kind 'guidance'), this one is {kind!r}")
    options: dict[str, Any] = _guided_options(args) if guided else {}
    options["device"] = args.device
    if args.n_action_steps is not None:
        options["n_action_steps"] = args.n_action_steps
    entry = args.policy_entry or ("reflective" if "reflector" in options else "guided" if guided else "checkpoint")
    params = inspect.signature(resolve_entry(entry)).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        unknown = sorted(set(options) - set(params))
        if unknown:
            raise ValueError(f"the rollout policy builder {entry!r} takes no option(s) {unknown}")
    return PolicySpec(entry, ckpt, options)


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
    from guides_pl.policies.checkpoint_io import local_checkpoint

    sources: list[str | None] = list(args.ckpt) if args.ckpt else [None]
    names = list(args.name) if args.name else None
    if names is not None and len(names) != len(sources):
        print(f"guides-pl evaluate: {len(names)} --name for {len(sources)} checkpoints", file=sys.stderr)
        return 2
    local: list[str | None] = []
    for source in sources:  # every checkpoint is checked before the first rollout
        if source is None:
            local.append(None)
            continue
        try:
            local.append(str(local_checkpoint(source)))
        except FileNotFoundError:
            print(f"guides-pl evaluate: checkpoint not found: {source}", file=sys.stderr)
            return 2
        _check_loadable(local[-1])  # CheckpointError / ZooError: one line and exit 2 (guides_pl.cli)
    out = Path(args.out)
    results = []
    for k, ckpt in enumerate(local):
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

        try:
            spec = _spec(args, ckpt)
        except (ValueError, OSError) as err:
            print(f"guides-pl evaluate: {err}", file=sys.stderr)
            return 2
        task = row or (f"{env_args.get('env_name', '?') if env_args else '?'}:{Path(ckpt).stem}"
                       if ckpt and len(sources) > 1 else None)
        with contextlib.redirect_stdout(sys.stderr):  # stdout carries the table only
            result = run_rollouts(spec, env_args, config, task=task, on_result=progress)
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
