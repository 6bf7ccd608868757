"""`guides-pl evaluate`: roll checkpoints out in robosuite and report success rates.

    guides-pl evaluate --ckpt runs/lift/last.ckpt --episodes 50 --workers 2 --horizon 400 --out out/
    guides-pl evaluate --ckpt guides.ckpt --instructor INSTRUCTOR --tau-sim 0.95 --out out/
    guides-pl evaluate --replay data/lift.hdf5 --episodes 4 --out out/     # env sanity check
    guides-pl evaluate --ckpt base.ckpt --backend ray --address auto --workers 0   # on a Ray cluster
    guides-pl evaluate --ckpt base.ckpt guides.ckpt control.ckpt::control.yaml --instructor INSTRUCTOR

Base and GUIDES checkpoints share one table: the guidance options apply to the GUIDES ones, and
`PATH::OPTIONS.yaml` gives one checkpoint its own, as the guided builder's options (the format of
`relabel-rollouts --options`; `guides_pl.evaluation.evaluate_checks`). Every
input is checked before the first rollout; an episode that cannot run for a configuration reason
stops the command (exit 2).

Prints a table (task, episodes, success rate with Wilson 95% interval, mean length) and writes
`<out>/result.json` (summary + every episode) and `<out>/success.png`. With `--videos K`, the
first K episodes of each checkpoint are saved under `<out>/videos/<row>/`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from guides_pl.evaluation.evaluate_checks import (
    OPTIONS_SEPARATOR,
    EvaluateError,
    add_guidance_args,
    check_env,
    check_guided,
    guidance_given,
    parse_env_args,
    row_args,
    sparse_query_error,
    split_ckpt_arg,
)
from guides_pl.evaluation.results import RolloutConfigError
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
    src.add_argument("--ckpt", nargs="+", action="extend", default=[], metavar="CKPT[::OPTIONS.yaml]",
                     help="checkpoint path(s) or zoo:NAME, base and GUIDES mixed; one table row each; "
                          "::OPTIONS.yaml gives one GUIDES checkpoint its own guidance options")
    src.add_argument("--replay", metavar="HDF5", help="replay this dataset's demos open-loop (env sanity check)")
    src.add_argument("--name", nargs="+", help="row names (default: task, or checkpoint file name when several)")
    src.add_argument("--policy-entry", default=None,
                     help="builder of the rollout policy, alias or module:function (default: checkpoint / guided)")
    src.add_argument("--n-action-steps", type=int, default=None, help="actions executed per chunk (default: all)")
    src.add_argument("--device", default="cpu", help="policy device: cpu, cuda, auto")
    g = p.add_argument_group("guidance (GUIDES checkpoints, i.e. guides_pl.kind == 'guidance'; base checkpoints "
                             "in the same table ignore it)")
    add_guidance_args(g)
    e = p.add_argument_group("environment")
    e.add_argument("--dataset", metavar="HDF5", help="take env_args from this dataset (overrides the checkpoint's)")
    e.add_argument("--env-args", metavar="JSON", help="env_args as JSON (overrides checkpoint and dataset)")
    e.add_argument("--env-name", help="run in this robosuite env instead (same kwargs)")
    r = p.add_argument_group("rollouts")
    r.add_argument("--episodes", type=int, default=50)
    r.add_argument("--workers", type=int, default=2,
                   help="env worker subprocesses (0: in this process); with --backend ray, Ray actors (0: one per CPU)")
    r.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where episodes run: this machine's worker processes, or Ray actors (guides-pl[ray])")
    r.add_argument("--address", default=None,
                   help="with --backend ray: the cluster to join (auto, HOST:PORT, ray://...; default: a local instance)")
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


def _env_args(args: argparse.Namespace, ckpt: str | None) -> tuple[dict[str, Any], str]:
    """(env_args, where they came from) for one row; no env metadata anywhere is an input error."""
    if args.env_args:
        env_args, origin = parse_env_args(args.env_args), "--env-args"
    elif args.dataset or args.replay:
        path = args.dataset or args.replay
        env_args, origin = env_args_from_dataset(path), f"{'--dataset' if args.dataset else '--replay'} {path}"
    else:  # MissingEnvMetadata names the file and the field and says what to pass instead
        env_args, origin = env_args_from_checkpoint(ckpt), f"checkpoint {ckpt}"
    if args.env_name:
        env_args, origin = {**env_args, "env_name": args.env_name}, f"--env-name {args.env_name}"
    return env_args, origin


def _check_loadable(ckpt: str) -> dict[str, Any]:
    """Fail before any rollout (and before anything is written) on a checkpoint that cannot be
    loaded: the file is read by the one weights-only reader, a base policy is built. Returns the
    checkpoint's metadata."""
    from guides_pl.evaluation.specs import read_checkpoint_metadata
    from guides_pl.policies.checkpoint_io import CheckpointError

    meta = read_checkpoint_metadata(ckpt)
    if meta.get("kind") == "guidance":
        missing = [k for k in ("base", "schedule") if k not in meta]
        if missing:
            raise CheckpointError(ckpt, f"guidance checkpoint lacks field(s) {['guides_pl.' + k for k in missing]}")
        return meta
    from guides_pl.policies.checkpoint import load_policy_module

    # robomimic prints while it builds a network ("Created GPT_Backbone ..."): stdout is the table's
    with contextlib.redirect_stdout(sys.stderr):
        load_policy_module(ckpt)
    return meta


def _guided_options(args: argparse.Namespace) -> dict[str, Any]:
    from guides_pl.zoo.resolve import resolve_path

    options: dict[str, Any] = {"source": args.guidance or "instructor"}
    if args.instructor == "zero-shot":
        options["instructor"] = {"zero_shot": True, "camera": args.instructor_camera}
    elif args.instructor:
        options["instructor"] = {"checkpoint": resolve_path(args.instructor), "camera": args.instructor_camera}
    if "instructor" in options:
        options["instructor"].update(getattr(args, "instructor_options", {}))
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
        try:
            options["reflector"] = json.loads(args.reflector) if is_inline else args.reflector
        except json.JSONDecodeError as err:
            raise EvaluateError(f"--reflector: not valid JSON ({err.msg} at column {err.colno})") from err
    return options


def _spec(args: argparse.Namespace, ckpt: str | None, guided: bool, where: str = "") -> PolicySpec:
    """The rollout policy for one row: demo replay, a GUIDES checkpoint, or a base policy."""
    import inspect

    from guides_pl.evaluation.specs import POLICY_ENTRIES, resolve_entry

    if args.replay:
        return PolicySpec("replay", options={"dataset": str(args.replay)})
    options: dict[str, Any] = {**_guided_options(args), **getattr(args, "extra_options", {})} if guided else {}
    options["device"] = args.device
    if args.n_action_steps is not None:
        options["n_action_steps"] = args.n_action_steps
    entry = args.policy_entry or ("reflective" if "reflector" in options else "guided" if guided else "checkpoint")
    target = POLICY_ENTRIES.get(entry, entry)
    if not target.startswith("guides_pl."):  # as relabel-rollouts --entry: never an arbitrary callable
        raise EvaluateError(f"--policy-entry {entry!r}: use one of {', '.join(POLICY_ENTRIES)} or a "
                            "'guides_pl.<module>:<function>' builder")
    try:
        builder = resolve_entry(entry)
    except (ValueError, ImportError) as err:
        raise EvaluateError(f"--policy-entry {entry!r}: {err}") from err
    if not inspect.isfunction(builder):
        raise EvaluateError(f"--policy-entry {entry!r}: {target} is not a function")
    module = sys.modules.get(builder.__module__)
    sources = getattr(module, "SOURCES", None)
    known = (*sources, *getattr(module, "SOURCE_ALIASES", {})) if sources is not None else ()  # old names too
    if sources is not None and options.get("source", sources[0]) not in known:
        raise EvaluateError(f"field source: {options['source']!r} is not one of {list(sources)}{where}")
    params = inspect.signature(builder).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        unknown = sorted(set(options) - set(params))
        if unknown:
            raise EvaluateError(f"the rollout policy builder {entry!r} takes no option(s) {unknown}{where}")
    return PolicySpec(entry, ckpt, options)


@dataclass
class _Row:
    """One table row, checked: its checkpoint, its options, its env."""

    ckpt: str | None
    args: argparse.Namespace
    guided: bool
    env_args: dict[str, Any]
    spec: PolicySpec


def _rows(args: argparse.Namespace) -> list[_Row]:
    """Every row's inputs, checked before the first rollout; raises EvaluateError (and the
    checkpoint / dataset errors of the layers below, each one line in `guides_pl.cli`)."""
    from guides_pl.policies.checkpoint_io import local_checkpoint

    if args.episodes < 1 or args.horizon < 1:
        raise EvaluateError("--episodes and --horizon must be >= 1")
    bounds = {"--workers": (args.workers, 0, None), "--videos": (args.videos, 0, None),
              "--video-size": (args.video_size, 16, 2048), "--n-action-steps": (args.n_action_steps, 1, None),
              "--timeout": (args.timeout, 1e-3, None)}
    for flag, (value, low, high) in bounds.items():
        if value is not None and (value < low or (high is not None and value > high)):
            raise EvaluateError(f"{flag} {value}: must be >= {low}" + (f" and <= {high}" if high else ""))
    if args.address is not None and args.backend != "ray":
        raise EvaluateError("--address is the Ray cluster's: give it with --backend ray")
    if args.backend == "ray":
        from guides_pl.extras import MissingExtraError, require

        try:
            require("ray")
        except MissingExtraError as err:
            raise EvaluateError(f"--backend ray: {err}") from err
    if args.replay and args.ckpt:
        raise EvaluateError("give --ckpt or --replay, not both")
    sources = [split_ckpt_arg(c) for c in args.ckpt] if args.ckpt else [(None, None)]
    if args.name is not None and len(args.name) != len(sources):
        raise EvaluateError(f"{len(args.name)} --name for {len(sources)} checkpoints")
    checked: list[tuple[str | None, str | None, bool, bool]] = []
    for source, options_file in sources:  # every checkpoint is checked before the first rollout
        if source is None:
            checked.append((None, None, False, False))
            continue
        try:
            local = str(local_checkpoint(source))
        except FileNotFoundError as err:
            raise EvaluateError(f"checkpoint not found: {source}") from err
        meta = _check_loadable(local)
        guided = meta.get("kind") == "guidance"
        if options_file is not None and not guided:
            raise EvaluateError(f"{source}{OPTIONS_SEPARATOR}{options_file}: guidance options for a base "
                                "checkpoint (guides_pl.kind is not 'guidance')")
        # a control arm's checkpoint (trained with guidance none) has no ψ_η to feed: it needs no source
        checked.append((local, options_file, guided, meta.get("guidance") == "none"))
    given = guidance_given(args)
    if given and not any(g for _, _, g, _ in checked):
        raise EvaluateError(f"{' '.join(given)}: these options need a GUIDES checkpoint (guides_pl.kind 'guidance'); "
                            f"{'this one is' if len(checked) == 1 else 'none of these is'} a base policy")
    rows, envs = [], {}
    for local, options_file, guided, unguided in checked:
        a = row_args(args, options_file)
        if guided and unguided and a.guidance is None:
            a.guidance = "none"
        where = f" (in {options_file})" if options_file else ""
        if guided:
            check_guided(a, local, where)
        env_args, origin = _env_args(a, local)
        check_env(env_args, origin, envs)
        rows.append(_Row(local, a, guided, env_args, _spec(a, local, guided, where)))
    return rows


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.ckpt and not args.replay:
        print("guides-pl evaluate: give --ckpt (path or zoo:NAME) or --replay HDF5", file=sys.stderr)
        return 2
    try:
        return _evaluate(args, argv)
    except (EvaluateError, MissingEnvMetadata, RolloutConfigError) as err:
        print(f"guides-pl evaluate: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2


def _evaluate(args: argparse.Namespace, argv: list[str] | None) -> int:
    from guides_pl.evaluation.report import format_details, format_table, plot_success, write_json
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts

    rows = _rows(args)
    out = Path(args.out)
    results = []
    for k, row in enumerate(rows):
        name = args.name[k] if args.name else None
        ckpt = row.ckpt
        video_row = name or (Path(ckpt).stem if ckpt else "replay")
        config = RolloutConfig(
            n_episodes=args.episodes, horizon=args.horizon, seed=args.seed, n_workers=args.workers,
            terminate_on_success=not args.no_terminate_on_success, video_episodes=args.videos,
            video_dir=str(out / "videos" / video_row), video_camera=args.camera, video_size=args.video_size,
            episode_timeout_s=args.timeout, mujoco_gl=args.mujoco_gl, backend=args.backend, address=args.address,
        )
        task = name or (f"{row.env_args.get('env_name', '?')}:{Path(ckpt).stem}" if ckpt and len(rows) > 1 else None)

        def progress(e: Any, n: int = args.episodes, row: _Row = row, task: str | None = task) -> None:
            if not args.quiet:
                print(f"  episode {e.index + 1}/{n} seed {e.seed}: {'success' if e.success else 'failure'} "
                      f"({e.reason}) in {e.length} steps", file=sys.stderr, flush=True)
            sparse = sparse_query_error(row.args, e, task or str(row.ckpt)) if row.guided else None
            if sparse:  # stops the run before its next episode (workers are stopped)
                raise EvaluateError(sparse)

        with contextlib.redirect_stdout(sys.stderr):  # stdout carries the table only
            result = run_rollouts(row.spec, row.env_args, config, task=task, on_result=progress)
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
