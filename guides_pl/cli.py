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
import sys
from collections.abc import Sequence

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
    "label": ("guides_pl.instructor.label_cli:main", "Write per-step Condition/Next Action labels into an HDF5."),
    "evaluate": ("guides_pl.evaluation.evaluate_cli:main", "Roll out a checkpoint in robosuite; print a success table."),
    "experiment": ("guides_pl.guidance.experiment_cli:main", "Run base / control / GUIDES arms from one base checkpoint."),
    "analyze": ("guides_pl.guidance.analyze_cli:main", "Analyses of guidance embeddings (t-SNE plot)."),
    "memory": ("guides_pl.reflector.memory_cli:main", "Inspect the Reflector's execution log: stats|export|import|prune."),
    "zoo": ("guides_pl.zoo.cli:main", "Model zoo: list | info | download | verify."),
    "quickstart": ("guides_pl.quickstart:main", "The README main job: collect -> base -> GUIDES -> rollout table."),
}


def _print_help() -> None:
    print("usage: guides-pl <command> [options]\n")
    print("GUIDES for PyTorch Lightning: upgrade pre-trained robot policies with semantic guidance.\n")
    print("Lightning commands (configured with --config YAML files; see configs/):")
    for name, text in LIGHTNING_COMMANDS.items():
        print(f"  {name:<12}{text}")
    print("\nguides-pl commands:")
    for name, (_, text) in COMMANDS.items():
        print(f"  {name:<12}{text}")
    print("\nRun `guides-pl <command> --help` for a command's options.")


def _run_lightning(argv: list[str]) -> int:
    from guides_pl.lightning_cli import run_lightning_cli

    return run_lightning_cli(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `guides-pl` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        _print_help()
        return 0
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
