"""`guides-pl experiment --config configs/experiments/<task>_guides_vs_control.yaml`."""

from __future__ import annotations

import argparse
import logging
import os
import sys


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="guides-pl experiment",
        description="Fine-tune control and GUIDES arms (and ablations) from one base checkpoint, roll all of them "
        "out on the same seeds, and write the side-by-side table (JSON, Markdown, PNG).",
    )
    p.add_argument("--config", required=True, help="experiment YAML (configs/experiments/*.yaml)")
    p.add_argument("--arms", nargs="*", default=None, help="only these arms (and the arms they reuse)")
    p.add_argument("--base-ckpt", default=None, help="override base_ckpt")
    p.add_argument("--output-dir", default=None, help="override output_dir")
    p.add_argument("--seeds", nargs="*", type=int, default=None, help="override the training seeds")
    p.add_argument("--episodes", type=int, default=None, help="override rollout.n_episodes")
    p.add_argument("--workers", type=int, default=None, help="override rollout.n_workers")
    p.add_argument("--skip-rollouts", action="store_true", help="train only (the table then has no success column)")
    p.add_argument("--dry-run", action="store_true", help="validate the config and print the plan")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    from guides_pl.experiments.experiment import ExperimentConfigError, load_experiment_config, run_experiment

    try:
        cfg = load_experiment_config(args.config)
    except (FileNotFoundError, ExperimentConfigError) as err:
        print(f"guides-pl experiment: {err}", file=sys.stderr)
        return 2
    if args.base_ckpt:
        cfg.base_ckpt = args.base_ckpt
    if args.output_dir:
        cfg.output_dir = args.output_dir
    if args.seeds:
        cfg.seeds = args.seeds
    if args.episodes is not None:
        cfg.rollout["n_episodes"] = args.episodes
    if args.workers is not None:
        cfg.rollout["n_workers"] = args.workers
    if args.arms:
        unknown = sorted(set(args.arms) - {a.name for a in cfg.arms})
        if unknown:
            print(f"guides-pl experiment: unknown arms {unknown}; the config has {[a.name for a in cfg.arms]}", file=sys.stderr)
            return 2
    if args.dry_run:
        print(f"experiment {cfg.name}: base {cfg.base_ckpt}, seeds {cfg.seeds}, rollouts {cfg.rollout}")
        for a in cfg.arms:
            what = "base checkpoint" if a.kind == "base" else (f"reuses {a.train_from}" if a.train_from else f"trains (guidance={a.guidance})")
            print(f"  {a.name:<24} {what}; rollout {a.rollout or '{}'}")
        return 0
    from guides_pl.experiments.experiment_report import format_markdown

    report = run_experiment(cfg, arms=args.arms, skip_rollouts=args.skip_rollouts)
    print(format_markdown(report))
    print(f"written to {os.path.join(cfg.output_dir, cfg.name)}/results.{{json,md,png}}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
