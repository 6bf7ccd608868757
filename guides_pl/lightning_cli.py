"""`GuidesCLI`: the LightningCLI behind `guides-pl fit|validate|test|predict`.

Configs compose: `--config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml
--config configs/trainer/cpu.yaml`. Models and data modules are chosen by `class_path` /
`init_args`, so any LightningModule / LightningDataModule of this package (or the user's) works.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from guides_pl.zoo.resolve import resolve_checkpoint_arg


def _wandb_usable() -> bool:
    """wandb is used unless disabled; without credentials it runs offline instead of prompting."""
    mode = os.environ.get("WANDB_MODE", "").lower()
    if mode in ("disabled", "off") or os.environ.get("GUIDES_PL_LOGGER", "").lower() == "csv":
        return False
    try:
        import wandb  # noqa: F401
    except ImportError:
        return False
    if not mode and not os.environ.get("WANDB_API_KEY") and not os.path.exists(os.path.expanduser("~/.netrc")):
        os.environ["WANDB_MODE"] = "offline"
    return True


def _build_cli_class() -> type:
    from lightning.pytorch.cli import LightningCLI

    class GuidesCLI(LightningCLI):
        """LightningCLI with guides-pl defaults: subclass mode for model and data, zoo names for
        checkpoints, wandb (offline without an account) or CSV logging."""

        def add_arguments_to_parser(self, parser: Any) -> None:
            parser.add_argument(
                "--experiment_name", type=str, default="guides-pl", help="Name used for run folders and loggers."
            )

        def before_instantiate_classes(self) -> None:
            cfg = self.config.get(self.subcommand, self.config) if self.subcommand else self.config
            trainer_cfg = cfg.get("trainer", {}) if hasattr(cfg, "get") else {}
            logger = trainer_cfg.get("logger") if hasattr(trainer_cfg, "get") else None
            if logger is not None and not _wandb_usable():
                _swap_wandb_for_csv(trainer_cfg)

    return GuidesCLI


def _swap_wandb_for_csv(trainer_cfg: Any) -> None:
    """Replace any WandbLogger in the trainer config by a CSVLogger writing to the same folder."""
    from jsonargparse import Namespace

    loggers = trainer_cfg["logger"]
    as_list = loggers if isinstance(loggers, list) else [loggers]
    out = []
    for lg in as_list:
        if isinstance(lg, Namespace | dict) and "WandbLogger" in str(lg.get("class_path", "")):
            init = lg.get("init_args", {}) or {}
            save_dir = init.get("save_dir", None) or "runs"
            name = init.get("name", None) or init.get("project", None) or "guides-pl"
            out.append(
                Namespace(
                    class_path="lightning.pytorch.loggers.CSVLogger",
                    init_args=Namespace(save_dir=save_dir, name=name),
                )
            )
            print("guides-pl: wandb disabled; logging to CSV instead.", file=sys.stderr)
        else:
            out.append(lg)
    trainer_cfg["logger"] = out if isinstance(loggers, list) else out[0]


def run_lightning_cli(argv: list[str]) -> int:
    """Run `fit|validate|test|predict`; returns the exit code (argument errors exit with 2)."""
    import lightning.pytorch as pl

    argv = resolve_checkpoint_arg(argv)
    cli_cls = _build_cli_class()
    try:
        cli_cls(
            model_class=pl.LightningModule,
            datamodule_class=pl.LightningDataModule,
            subclass_mode_model=True,
            subclass_mode_data=True,
            args=argv,
            save_config_kwargs={"overwrite": True},
            auto_configure_optimizers=False,
        )
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0

