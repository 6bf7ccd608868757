"""The `guides-pl` command line.

Two kinds of subcommands share one entry point:

* Lightning's own (`fit`, `validate`, `test`, `predict`), served by :class:`GuidesCLI`, a
  :class:`lightning.pytorch.cli.LightningCLI` subclass configured by composable YAML files under
  `configs/` (`--config data.yaml --config policy.yaml --config trainer.yaml`).
* The project's own (`collect`, `label`, `evaluate`, ...), each a small argparse program in the
  layer it belongs to. They are registered by dotted path in :data:`COMMANDS` and imported only
  when run, so `guides-pl --help` stays fast (lightning alone takes ~5 s to import).
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence

DEBUG_ENV = "GUIDES_PL_DEBUG"

# The project's errors about its input ("module:Class"): each becomes one line on stderr and exit
# code 2. They are looked up in sys.modules only (a class whose module was never imported cannot
# have been raised), so the handler imports nothing and `--help` stays fast.
USER_ERRORS: tuple[str, ...] = (
    "guides_pl.policies.checkpoint_io:CheckpointError",
    "guides_pl.data.validate:DatasetError",
    "guides_pl.instructor.vocabulary:LabelVocabularyError",
    "guides_pl.zoo.download:ZooError",
    "guides_pl.zoo.manifest:ManifestError",
    "guides_pl.zoo.archive:ArchiveError",
    "guides_pl.reflector.memory.schema:ExecutionLogError",
    "guides_pl.lightning_cli:ConfigError",
    "guides_pl.experiments.experiment:ExperimentConfigError",
    "guides_pl.evaluation.specs:MissingEnvMetadata",
    "guides_pl.evaluation.results:RolloutConfigError",
    "guides_pl.openai_client:ChatUnavailableError",
    "guides_pl.reflector.llm:LLMUnavailableError",
    "guides_pl.experiments.diagnostics.rewrite:RewriteRuleError",
    "guides_pl.mapping_file:MappingFileError",
    "jsonargparse:ArgumentError",
    "argparse:ArgumentError",
)

LIGHTNING_COMMANDS: dict[str, str] = {
    "fit": "Train a model (base policy, GUIDES fine-tune or Instructor) from --config files.",
    "validate": "Run the validation loop of a model on a data module.",
    "test": "Run the test loop of a model on a data module.",
    "predict": "Run prediction with a model on a data module.",
}

# name -> ("module:function", one-line help). Each function takes argv (list[str]) and returns
# an exit code. Modules live in the layer that owns the behaviour, never here.
COMMANDS: dict[str, tuple[str, str]] = {
    "collect": ("guides_pl.envs.collect_cli:main", "Collect scripted-expert demos into a robomimic HDF5."),
    "object-keys": ("guides_pl.envs.object_keys:main", "Split obs/object into robosuite's named object observables."),
    "label": ("guides_pl.instructor.label_cli:main", "Write per-step Condition/Next Action labels into an HDF5."),
    "evaluate": ("guides_pl.evaluation.evaluate_cli:main", "Roll out checkpoints (base and GUIDES) in robosuite; print one success table."),
    "experiment": ("guides_pl.experiments.experiment_cli:main", "Run base / control / GUIDES arms from one base checkpoint."),
    "analyze": ("guides_pl.experiments.analyze_cli:main", "Analyses: tsne | headline | sweep | agreement."),
    "relabel-rollouts": ("guides_pl.experiments.dagger:main", "Roll out a policy; write its states with expert-oracle labels (DAgger)."),
    "memory": ("guides_pl.reflector.memory.cli:main", "Inspect and seed the Reflector's execution log: stats|export|import|prune|seed."),
    "reflector": ("guides_pl.experiments.reflector_cli:main", "Reflector tools: calibrate (tau for a target trigger rate), frames (examples on held-out frames), batches (success per batch as the log grows)."),
    "zoo": ("guides_pl.zoo.cli:main", "Model zoo: list | info | download | verify."),
    "quickstart": ("guides_pl.quickstart:main", "The README main job: collect -> base -> GUIDES -> rollout table."),
    "upgrade": ("guides_pl.upgrade:main", "Your robomimic checkpoint + HDF5 -> GUIDES and control fine-tunes -> before/after table."),
    "render": ("guides_pl.envs.render_cli:main", "Render camera images into an HDF5 from its demos' simulator states."),
    "convert": ("guides_pl.data.convert:main", "Convert a robomimic HDF5 to a LeRobot v3 dataset folder, or back."),
}


def _print_help() -> None:
    width = max(12, 2 + max(len(n) for n in (*LIGHTNING_COMMANDS, *COMMANDS)))  # a space after the longest name
    print("usage: guides-pl <command> [options]    (guides-pl --version)\n")
    print("GUIDES for PyTorch Lightning: upgrade pre-trained robot policies with semantic guidance.\n")
    print("Lightning commands (configured with --config YAML files; see configs/):")
    for name, text in LIGHTNING_COMMANDS.items():
        print(f"  {name:<{width}}{text}")
    print("\nguides-pl commands:")
    for name, (_, text) in COMMANDS.items():
        print(f"  {name:<{width}}{text}")
    print("\nRun `guides-pl <command> --help` for a command's options.")


def _run_lightning(argv: list[str]) -> int:
    from guides_pl.lightning_cli import run_lightning_cli

    return run_lightning_cli(argv)


def _is_user_error(err: BaseException) -> bool:
    for target in USER_ERRORS:
        module_name, cls_name = target.split(":")
        cls = getattr(sys.modules.get(module_name), cls_name, None)
        if isinstance(cls, type) and isinstance(err, cls):
            return True
    # OSError: a missing / unreadable / malformed input file (h5py raises OSError for non-HDF5 files).
    return isinstance(err, OSError)


def user_error(err: BaseException) -> BaseException | None:
    """The project input error `err` is or wraps, or None for a bug. jsonargparse wraps an error
    raised while instantiating a class in "Does not validate against any of the Union subtypes":
    the first project error down the `__cause__` / `__context__` chain is the one to report."""
    seen = set()
    node: BaseException | None = err
    while node is not None and id(node) not in seen:
        seen.add(id(node))
        if _is_user_error(node) and not _is_wrapper(node):
            return node
        node = node.__cause__ or node.__context__
    return err if _is_user_error(err) else None


def _is_wrapper(err: BaseException) -> bool:
    return "Does not validate against any of the Union subtypes" in str(err) or "Problem with given class_path" in str(err)


def one_line(err: BaseException, limit: int = 600) -> str:
    """The error as one line: its message's lines joined, the file named for an OSError."""
    if isinstance(err, OSError) and err.filename and err.strerror:
        text = f"{err.filename}: {err.strerror}"
    else:
        text = " ".join(ln.strip() for ln in str(err).splitlines() if ln.strip()) or type(err).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `guides-pl` console script.

    The project's input errors (bad dataset, checkpoint, config, zoo entry, execution log, a
    missing file) end in one line on stderr and exit code 2; `--debug` (anywhere on the command
    line) or GUIDES_PL_DEBUG=1 shows the traceback instead. Other exceptions are bugs and keep
    their traceback."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get(DEBUG_ENV, "").lower() not in ("", "0", "false", "no")
    if "--debug" in args:
        args.remove("--debug")
        debug = True
    try:
        return _dispatch(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print("guides-pl: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        cause = None if debug else user_error(err)
        if cause is None:
            raise
        name = args[0] if args else ""
        where = _class_path_of(err) if cause is not err else ""
        print(f"guides-pl {name}: error: {one_line(cause)}{where}", file=sys.stderr)
        return 2


def _class_path_of(err: BaseException) -> str:
    """" (while building CLASS)" from a jsonargparse instantiation error, when it says."""
    import re

    m = re.search(r"class_path='([\w.]+)'", str(err))
    return f" (while building {m.group(1)})" if m else ""


def _shipped_configs(args: list[str]) -> list[str]:
    """`--config configs/...` names the shipped copy when the path is not there: the docs' commands
    run from any folder once the package is installed (its configs are package data)."""
    from pathlib import Path

    from guides_pl.shipped import shipped_config

    out = list(args)
    for i, arg in enumerate(out):
        flag, eq, value = arg.partition("=")
        if flag != "--config":
            continue
        if not eq:
            if i + 1 >= len(out):
                break
            value = out[i + 1]
        if Path(value).parts[:1] != ("configs",) or Path(value).exists():
            continue
        found = shipped_config(value)
        if found is not None:
            if eq:
                out[i] = f"--config={found}"
            else:
                out[i + 1] = str(found)
    return out


def _dispatch(args: list[str]) -> int:
    if not args or args[0] in ("-h", "--help", "help"):
        _print_help()
        return 0
    if args[0] == "--version":
        from guides_pl import __version__

        print(f"guides-pl {__version__}")
        return 0
    args = _shipped_configs(args)
    name, rest = args[0], args[1:]
    if name in LIGHTNING_COMMANDS:
        return _run_lightning(args)
    if name in COMMANDS:
        target, _ = COMMANDS[name]
        module_name, func_name = target.split(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name and err.name.startswith("guides_pl"):
                print(f"guides-pl: command {name!r} is not available in this build ({err.name}).", file=sys.stderr)
                return 2
            raise
        return int(getattr(module, func_name)(rest) or 0)
    print(f"guides-pl: unknown command {name!r}. Run `guides-pl --help`.", file=sys.stderr)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
