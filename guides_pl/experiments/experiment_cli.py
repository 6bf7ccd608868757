"""`guides-pl experiment --config configs/experiments/<task>_guides_vs_control.yaml`.

The config is parsed as `fit`'s are (`guides_pl.experiments.experiment_config`): repeated
`--config` files compose (later ones override earlier ones; a file's `__base__` is read before
it), dotted options override any field (`--rollout.n_episodes 5`, `--rollout_policy.tau_sim 0.9`),
and `--print_config` prints the composed config. Config files are applied first, then the dotted
options, whatever their order on the command line.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import TYPE_CHECKING

from guides_pl.progress import configure_cli_logging

if TYPE_CHECKING:
    from guides_pl.experiments.experiment_config import ExperimentConfig


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints the whole usage)
        print(f"guides-pl experiment: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="guides-pl experiment", allow_abbrev=False,
        description="Fine-tune control and GUIDES arms (and ablations) from one base checkpoint, roll all of them "
        "out on the same seeds, and write the side-by-side table (JSON, Markdown, PNG). Any config field but "
        "the arms can be set with a dotted option (--rollout.n_episodes 5, --finetune.lr 3e-4).",
    )
    p.add_argument("--config", action="append", default=[], help="experiment YAML (configs/experiments/*.yaml); "
                   "repeat to compose, later files override earlier ones")
    p.add_argument("--print_config", action="store_true", help="print the composed config (YAML) and exit")
    p.add_argument("--arms", nargs="*", default=None, help="only these arms (and the arms they reuse)")
    p.add_argument("--skip-rollouts", action="store_true", help="train only (the table then has no success column)")
    p.add_argument("--dry-run", action="store_true", help="validate the config and print the plan")
    # shorthands of dotted options, kept for older command lines
    p.add_argument("--base-ckpt", default=None, help="= --base_ckpt")
    p.add_argument("--output-dir", default=None, help="= --output_dir")
    p.add_argument("--seeds", nargs="*", default=None, help="override the training seeds (0 1 2 or [0, 1, 2])")
    p.add_argument("--episodes", type=int, default=None, help="= --rollout.n_episodes")
    p.add_argument("--workers", type=int, default=None, help="= --rollout.n_workers")
    p.add_argument("--backend", choices=("local", "ray"), default=None,
                   help="= --rollout.backend: rollouts in local worker processes or on Ray actors (guides-pl[ray])")
    p.add_argument("--address", default=None, help="= --rollout.address: the Ray cluster (default: a local instance)")
    p.add_argument("--parallel-arms", action="store_true", help="= --parallel_arms.enabled true: with --backend ray, "
                   "each arm's fine-tune and rollouts are Ray tasks, side by side where the cluster has room "
                   "(--parallel_arms.cpus N CPUs each, --parallel_arms.gpus G GPUs per fine-tune)")
    return p


def overrides_of(args: argparse.Namespace, rest: list[str]) -> list[str]:
    """The dotted options of the command line, the shorthands among them."""
    out = list(rest)
    for flag, value in (("--base_ckpt", args.base_ckpt), ("--output_dir", args.output_dir),
                        ("--rollout.n_episodes", args.episodes), ("--rollout.n_workers", args.workers),
                        ("--rollout.backend", args.backend), ("--rollout.address", args.address)):
        if value is not None:
            out += [flag, str(value)]
    if args.parallel_arms:
        out += ["--parallel_arms.enabled", "true"]
    if args.seeds is not None:
        given = " ".join(args.seeds).strip()
        out += ["--seeds", given if given.startswith("[") else "[" + ", ".join(args.seeds) + "]"]
    return out


def _check_backend(cfg: ExperimentConfig) -> None:
    """Before hours of fine-tuning: a Ray backend needs ray installed; an address needs the
    backend (`parallel_arms` was checked when the config was loaded)."""
    from guides_pl.experiments.experiment import ExperimentConfigError
    from guides_pl.extras import MissingExtraError, require

    rollout = cfg.rollout or {}
    if rollout.get("address") is not None and rollout.get("backend", "local") != "ray":
        raise ExperimentConfigError(cfg.source, "rollout.address: the Ray cluster's address needs rollout.backend ray")
    if rollout.get("backend") == "ray":
        try:
            require("ray")
        except MissingExtraError as err:
            raise ExperimentConfigError(cfg.source, f"rollout.backend ray: {err}") from err


def main(argv: list[str] | None = None) -> int:
    args, rest = build_parser().parse_known_args(argv)
    configure_cli_logging(logging.INFO)  # each record once (libraries print through their own handlers)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    from guides_pl.experiments.experiment import ExperimentConfigError, load_experiment
    from guides_pl.experiments.runner import run_experiment

    try:
        if not args.config:
            raise ExperimentConfigError("command line", "--config is required (an experiment YAML)")
        cfg = load_experiment(args.config, overrides_of(args, rest))
        if args.arms:
            unknown = sorted(set(args.arms) - {a.name for a in cfg.arms})
            if unknown:
                raise ExperimentConfigError("--arms", f"unknown arms {unknown}; the config has {[a.name for a in cfg.arms]}")
    except ExperimentConfigError as err:
        print(f"guides-pl experiment: {err}", file=sys.stderr)
        return 2
    if args.print_config:
        import yaml

        order = ["name", "description", "base_ckpt", "output_dir", "evaluator", "data", "finetune", "trainer", "seeds",
                 "rollout", "parallel_arms", "rollout_policy", "arms"]
        doc = dict(sorted(cfg.composed.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)))
        print(yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=120), end="")
        return 0
    try:
        _check_backend(cfg)
    except ExperimentConfigError as err:
        print(f"guides-pl experiment: {err}", file=sys.stderr)
        return 2
    if args.dry_run:
        from guides_pl.experiments.experiment_config import missing_inputs

        missing = missing_inputs(cfg)
        if missing:  # what the run would stop on, hours in
            print(f"guides-pl experiment: {cfg.source}: " + "; ".join(missing), file=sys.stderr)
            return 2
        print(f"experiment {cfg.name}: base {cfg.base_ckpt}, seeds {cfg.seeds}, rollouts {cfg.rollout}")
        for a in cfg.arms:
            what = "base checkpoint" if a.kind == "base" else (f"reuses {a.train_from}" if a.train_from else f"trains (guidance={a.guidance})")
            print(f"  {a.name:<24} {what}; rollout {a.rollout or '{}'}")
        return 0
    from guides_pl.experiments.experiment_report import format_markdown

    try:
        report = run_experiment(cfg, arms=args.arms, skip_rollouts=args.skip_rollouts)
    except ExperimentConfigError as err:  # an option found wrong once the run builds what it names
        print(f"guides-pl experiment: {err}", file=sys.stderr)
        return 2
    print(format_markdown(report))
    print(f"written to {os.path.join(cfg.output_dir, cfg.name)}/results.{{json,md,png}}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
