"""What `guides-pl evaluate` checks before its first rollout, and its per-checkpoint options.

Every input is checked before any episode runs, so a wrong option is one line and exit 2, never a
table of 0% rows: the checkpoints load, each GUIDES checkpoint has an instruction source with
what that source needs, the environment (from `--env-args`, `--dataset`, the checkpoint, with
`--env-name`) builds, and the similarity gate can query more than once per episode.

Per-checkpoint guidance options: `--ckpt PATH::OPTIONS.yaml` reads the guided rollout policy's
options in the one format the other commands use (`relabel-rollouts --options`, an experiment's
`rollout_policy`, `configs/rollout/*.yaml`: the keyword arguments of
`guides_pl.guidance.rollout_policy:from_spec`, e.g. `{source: instructor, instructor: {checkpoint:
zoo:lift-instructor-tiny, camera: agentview}, tau_sim: 0.9, gate_reference: last_query}`), plus
`allow_sparse_queries`. They override the command line's guidance options for that checkpoint
alone. The command line's guidance options apply to every GUIDES checkpoint; base checkpoints in
the same table ignore them.

The gate (docs/architecture.md, "Rollout policies"): τ_sim = -1 queries the source once per
episode by construction, which is refused before rollout; whether consecutive frames ever differ
enough under τ_sim < 1 is known only from a rollout, so an episode of at least
`SPARSE_MIN_PLANS` planning steps in which the source was asked once stops the command after that
episode. `--allow-sparse-queries` accepts both.
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path
from typing import Any

from guides_pl.mapping_file import MappingFileError, read_mapping

# An episode this long (planning steps) with one source call is a gate that never reopened.
SPARSE_MIN_PLANS = 20
OPTIONS_SEPARATOR = "::"
# the command line's guidance options (argparse dests), which an options file may also set
GUIDANCE_OPTIONS = ("guidance", "instructor", "instructor_camera", "labels", "instruction", "tau_sim",
                    "gate_reference", "gate", "reflector", "allow_sparse_queries")
SOURCES = ("instructor", "demo_oracle", "random", "fixed", "none")
#: old names still accepted (the guided builder logs what to write instead)
SOURCE_ALIASES = {"oracle": "demo_oracle"}


class EvaluateError(ValueError):
    """An input of `guides-pl evaluate` that cannot work; one line naming the option or file."""


def add_guidance_args(g: Any, defaults: bool = True) -> None:
    """The guidance options, on the command line (`g`: an argument group) and in an options file."""
    none: Any = None if defaults else argparse.SUPPRESS
    g.add_argument("--guidance", choices=(*SOURCES, *SOURCE_ALIASES), default=none,
                   help="instruction source of a GUIDES checkpoint (default: instructor)")
    g.add_argument("--instructor", metavar="CKPT", default=none,
                   help="Instructor checkpoint folder/archive, zoo:NAME, or 'zero-shot'")
    g.add_argument("--instructor-camera", default="agentview" if defaults else argparse.SUPPRESS,
                   help="camera the Instructor sees")
    g.add_argument("--labels", nargs="+", metavar="HDF5", default=none,
                   help="labeled demos (demo_oracle source; random source's vocabulary)")
    g.add_argument("--instruction", default=none, help="the text of the 'fixed' source")
    g.add_argument("--tau-sim", type=float, default=none, help="similarity-gate threshold τ_sim (paper: 0.95)")
    g.add_argument("--gate-reference", choices=["previous", "last_query"], default=none,
                   help="compare each frame with the previous one (paper) or with the last queried one")
    g.add_argument("--gate", choices=("auto", "phi", "clip"), default=none, help="similarity-gate features")
    g.add_argument("--reflector", metavar="JSON", default=none,
                   help="Reflector options: a configs/reflector/*.yaml file, an execution-log path, or inline JSON")
    g.add_argument("--allow-sparse-queries", action="store_true", default=False if defaults else argparse.SUPPRESS,
                   help="run even when the gate asks the source only once per episode (refused otherwise)")


def guidance_given(args: argparse.Namespace) -> list[str]:
    """The guidance options set on the command line (those that mean "this is a GUIDES rollout")."""
    names = ("guidance", "instructor", "labels", "instruction", "tau_sim", "gate_reference", "gate", "reflector")
    return ["--" + n.replace("_", "-") for n in names if getattr(args, n, None) is not None]


def split_ckpt_arg(text: str) -> tuple[str, str | None]:
    """`PATH` or `PATH::OPTIONS.yaml` → (path, options file or None)."""
    if OPTIONS_SEPARATOR in text:
        path, options = text.rsplit(OPTIONS_SEPARATOR, 1)
        if not path or not options:
            raise EvaluateError(f"--ckpt {text!r}: expected PATH or PATH{OPTIONS_SEPARATOR}OPTIONS.yaml")
        return path, options
    return text, None


def _option_value(path: str, action: argparse.Action, value: Any, key: str) -> Any:
    """One options-file value checked and converted as the command line's option would be."""
    if action.dest == "allow_sparse_queries":
        if not isinstance(value, bool):
            raise EvaluateError(f"{path}: field {key}: expected true or false, got {value!r}")
        return value
    if action.nargs == "+":  # --labels: one or more files
        items = [value] if isinstance(value, str) else value
        if not isinstance(items, list) or not items or not all(isinstance(v, str) and v for v in items):
            raise EvaluateError(f"{path}: field {key}: expected a file or a list of files, got {value!r}")
        return list(items)
    if action.dest == "reflector" and isinstance(value, dict):
        return json.dumps(value)
    if isinstance(value, bool | list | dict):
        raise EvaluateError(f"{path}: field {key}: expected one value, got {value!r}")
    try:
        converted = action.type(value) if callable(action.type) else str(value)
    except (TypeError, ValueError) as err:
        raise EvaluateError(f"{path}: field {key}: expected a number, got {value!r}") from err
    # `source` is checked against the builder's own SOURCES (`evaluate_cli._spec`): it may name more
    if action.choices is not None and converted not in action.choices and key != "source":
        raise EvaluateError(f"{path}: field {key}: {converted!r} is not one of {list(action.choices)}")
    return converted


# options-file key (the builder's) -> the command line's option (argparse dest)
FILE_KEYS = {"source": "guidance", "dataset": "labels", "instruction": "instruction", "tau_sim": "tau_sim",
             "gate": "gate", "gate_reference": "gate_reference", "reflector": "reflector",
             "allow_sparse_queries": "allow_sparse_queries"}


def row_args(args: argparse.Namespace, options_file: str | None) -> argparse.Namespace:
    """`args` with the options of `options_file` (YAML mapping, see the module docstring) applied
    on top; keys of the builder that the command line has no option for land in
    `extra_options` (checked against the builder's signature with the others)."""
    out = copy.copy(args)
    out.extra_options, out.instructor_options = {}, {}
    if options_file is None:
        return out
    try:
        doc = read_mapping(options_file, what="rollout options")
    except MappingFileError as err:
        raise EvaluateError(str(err)) from err
    parser = argparse.ArgumentParser(prog=options_file, add_help=False)
    add_guidance_args(parser, defaults=False)
    actions = {a.dest: a for a in parser._actions if a.dest in GUIDANCE_OPTIONS}
    for key, value in doc.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise EvaluateError(f"{options_file}: {key!r} is not an option name")
        if value is None:  # null: the command line's value
            continue
        if key == "instructor":
            _instructor_options(options_file, value, out)
        elif key in FILE_KEYS:
            setattr(out, FILE_KEYS[key], _option_value(options_file, actions[FILE_KEYS[key]], value, key))
        elif key in ("seed", "device"):
            raise EvaluateError(f"{options_file}: field {key}: set by evaluate's --{key} for every row")
        else:
            out.extra_options[key] = value
    return out


def _instructor_options(path: str, value: Any, out: argparse.Namespace) -> None:
    """`instructor: PATH`, or `{checkpoint: PATH, camera: CAM, ...}`, or `{zero_shot: true}`."""
    if isinstance(value, str):
        out.instructor = value
        return
    if not isinstance(value, dict):
        raise EvaluateError(f"{path}: field instructor: expected a path or a mapping, got {value!r}")
    rest = dict(value)
    if rest.pop("zero_shot", False) is True:
        out.instructor = "zero-shot"
    elif isinstance(rest.get("checkpoint"), str):
        out.instructor = rest.pop("checkpoint")
    else:
        raise EvaluateError(f"{path}: field instructor: needs checkpoint (a path, zoo:NAME) or zero_shot: true")
    if "camera" in rest:
        if not isinstance(rest["camera"], str):
            raise EvaluateError(f"{path}: field instructor.camera: expected a camera name, got {rest['camera']!r}")
        out.instructor_camera = rest.pop("camera")
    out.instructor_options = rest


def check_guided(args: argparse.Namespace, ckpt: str, where: str) -> None:
    """The guidance options of one GUIDES checkpoint name a source with what it needs, files that
    exist, and a gate that can reopen. `where` names the options' origin in messages."""
    source = args.guidance or "instructor"
    if source == "instructor" and not args.instructor:
        raise EvaluateError(
            f"{ckpt}: a GUIDES checkpoint needs an instruction source and its default is the Instructor: give "
            f"--instructor (folder, archive, zoo:NAME or zero-shot){where}, or --guidance demo_oracle|random --labels "
            "HDF5, --guidance fixed --instruction TEXT, --guidance none (no guidance)")
    if source in ("demo_oracle", "oracle", "random") and not args.labels:
        raise EvaluateError(f"{ckpt}: --guidance {source} needs --labels HDF5 (labeled demos){where}")
    if source == "fixed" and not args.instruction:
        raise EvaluateError(f"{ckpt}: --guidance fixed needs --instruction TEXT{where}")
    files = list(args.labels or []) if source in ("demo_oracle", "oracle", "random") else []
    if source == "instructor" and args.instructor != "zero-shot" and not str(args.instructor).startswith("zoo:"):
        files.append(args.instructor)
    for f in files:
        if not Path(f).exists():
            raise EvaluateError(f"{f}: no such file or folder (given for {ckpt}{where})")
    if args.tau_sim is not None and not -1.0 <= args.tau_sim <= 1.0:
        raise EvaluateError(f"--tau-sim {args.tau_sim}{where}: a cosine similarity threshold lies in [-1, 1]")
    if args.tau_sim is not None and args.tau_sim <= -1.0 and source not in ("fixed", "none") \
            and not args.allow_sparse_queries:
        raise EvaluateError(f"--tau-sim {args.tau_sim}{where}: the gate would ask the {source} source once per "
                            "episode (no similarity is below -1); add --allow-sparse-queries to run it anyway")


def sparse_query_error(args: argparse.Namespace, episode: Any, task: str) -> str | None:
    """The message that stops the command when a finished episode shows a gate that never
    reopened (see the module docstring), else None."""
    g = episode.guidance or {}
    if args.allow_sparse_queries or (args.guidance or "instructor") in ("fixed", "none") or "source_calls" not in g:
        return None
    plans, calls = int(g.get("planning_steps", 0)), int(g.get("source_calls", 0))
    if calls > 1 or plans < SPARSE_MIN_PLANS:
        return None
    tau = args.tau_sim if args.tau_sim is not None else "0.95 (default)"
    reference = args.gate_reference or "previous (default)"
    return (f"{task}: episode {episode.index} (seed {episode.seed}) asked the instruction source {calls} time in "
            f"{plans} planning steps (query rate {g.get('query_rate', 0.0):.3f}; --tau-sim {tau}, --gate-reference "
            f"{reference}): consecutive frames never differed enough; use --gate-reference last_query or a higher "
            "--tau-sim, or add --allow-sparse-queries to run it anyway")


def parse_env_args(text: str) -> dict[str, Any]:
    """`--env-args` JSON → robomimic env_args (a mapping with 'env_name')."""
    try:
        env_args = json.loads(text)
    except json.JSONDecodeError as err:
        raise EvaluateError(f"--env-args: not valid JSON ({err.msg} at line {err.lineno}, column {err.colno})") from err
    if not isinstance(env_args, dict) or not isinstance(env_args.get("env_name"), str):
        raise EvaluateError("--env-args: expected a JSON object with an 'env_name' string, like a dataset's "
                            "data.attrs['env_args']")
    if not isinstance(env_args.get("env_kwargs", {}), dict):
        raise EvaluateError("--env-args: field env_kwargs: expected a JSON object")
    return env_args


def check_env(env_args: dict[str, Any], origin: str, cache: dict[str, str | None]) -> None:
    """Build (and close) the env `env_args` describe, once per distinct env_args: an unknown env
    name or bad kwargs fail here, before any worker starts."""
    key = json.dumps(env_args, sort_keys=True, default=str)
    if key not in cache:
        from guides_pl.envs import make_env

        try:
            with make_env(env_args, camera=[]):
                cache[key] = None
        except Exception as err:  # noqa: BLE001 - robosuite raises bare Exceptions; reported as one line
            text = " ".join(str(err).split())
            cache[key] = f"{origin}: env {env_args.get('env_name')!r} cannot be built: {text[:400]}"
    if cache[key]:
        raise EvaluateError(cache[key])
