"""`GuidesCLI`: the LightningCLI behind `guides-pl fit|validate|test|predict`.

Configs compose: `--config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml
--config configs/trainer/cpu.yaml`. Models and data modules are chosen by `class_path` /
`init_args`, so any LightningModule / LightningDataModule of this package (or the user's) works.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any

from guides_pl.progress import swap_progress_bar_in_logs
from guides_pl.zoo.resolve import resolve_checkpoint_arg

log = logging.getLogger(__name__)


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

        def parse_arguments(self, parser: Any, args: Any) -> None:
            super().parse_arguments(parser, args)
            secure_ckpt_path(self.config)

        def _parse_ckpt_path(self) -> None:
            # Lightning's own reads `hyper_parameters` as stored; ours maps old class paths to the
            # current ones and refuses a robomimic file with one line (policies/checkpoint.py).
            sub = self.config.get("subcommand")
            ckpt_path = self.config[sub].get("ckpt_path") if sub else None
            if not ckpt_path or not os.path.isfile(str(ckpt_path)):
                return
            from guides_pl.policies.checkpoint import resume_hparams

            hparams = resume_hparams(str(ckpt_path))
            hparams.pop("_instantiator", None)
            if not hparams:
                return
            if "_class_path" in hparams:
                hparams = {"class_path": hparams.pop("_class_path"), "dict_kwargs": hparams}
            self.config = self.parser.parse_object({sub: {"model": hparams}}, self.config)

        def before_fit(self) -> None:
            check_action_width(self.datamodule)
            keep_fast_dev_run_in_memory(self.trainer)
            swap_progress_bar_in_logs(self.trainer)

        def after_fit(self) -> None:
            report_fit(self.trainer, self.model)

        def before_validate(self) -> None:
            swap_progress_bar_in_logs(self.trainer)

        before_test = before_predict = before_validate

        def before_instantiate_classes(self) -> None:
            cfg = self.config.get(self.subcommand, self.config) if self.subcommand else self.config
            trainer_cfg = cfg.get("trainer", {}) if hasattr(cfg, "get") else {}
            logger = trainer_cfg.get("logger") if hasattr(trainer_cfg, "get") else None
            if logger is not None and not _wandb_usable():
                _swap_wandb_for_csv(trainer_cfg)
            elif logger is not None and cfg.get("ckpt_path"):
                _resume_wandb_run(trainer_cfg, cfg["ckpt_path"])

    return GuidesCLI


def report_fit(trainer: Any, module: Any) -> None:
    """The last lines of `fit` on stdout: where the checkpoints went and, for a GUIDES fine-tune,
    the E_eta it trained (and how it was chosen)."""
    if not trainer.is_global_zero:
        return
    written = []
    for cb in trainer.checkpoint_callbacks:
        for kind, path in (("last", getattr(cb, "last_model_path", "")), ("best", getattr(cb, "best_model_path", ""))):
            if path and os.path.isfile(path) and path not in [p for _, p in written]:
                written.append((kind, path))
    if written:
        print("guides-pl fit: checkpoint " + "; ".join(f"{kind} {path}" for kind, path in written))
    else:
        print("guides-pl fit: no checkpoint written (checkpointing is off, or fast_dev_run)")
    describe = getattr(getattr(module, "schedule", None), "describe", None)
    if callable(describe):
        print(f"guides-pl fit: {describe()}")


def keep_fast_dev_run_in_memory(trainer: Any) -> None:
    """`fast_dev_run` writes no checkpoint. Lightning 2.6 suppresses them, except the `save_last`
    one `ModelCheckpoint.on_train_end` writes anyway: with the logger replaced by a dummy it
    lands in `<cwd>/checkpoints/`, outside any run directory."""
    if trainer.fast_dev_run:
        for cb in trainer.checkpoint_callbacks:
            cb.save_last = False


def check_action_width(datamodule: Any) -> None:
    """Refuse to train on actions whose width differs from the environment's (`fit` used to accept
    5- and 9-wide actions on Lift, whose env takes 7): `guides_pl.envs.action_width`, the check
    `label` runs too. Files that do not exist yet (collect_if_missing) are not checked.

    Raises:
        DatasetError: naming the file, the demo and `actions`, with both widths.
    """
    from guides_pl.data.datamodule import RobomimicDataModule

    if not isinstance(datamodule, RobomimicDataModule):
        return
    from guides_pl.envs.action_width import check_file_action_width

    for path in datamodule.paths:
        if path.is_file():
            check_file_action_width(path)


def secure_ckpt_path(config: Any) -> None:
    """Put `ckpt_path` through the project's one checkpoint reader before Lightning sees it.

    Lightning 2.6 loads an http(s) `ckpt_path` with `torch.load(weights_only=False)`: a pickle
    payload in it would run. Here URLs are refused, `zoo:NAME` is fetched by the zoo's checksummed
    downloader, the local file is read once with `weights_only=True` (a payload is refused with a
    clean `CheckpointError`), and Lightning is told to load it with `weights_only=True` too."""
    from guides_pl.policies.checkpoint_io import LIGHTNING_KEYWORDS, local_checkpoint, read_checkpoint

    sub = config.get("subcommand") if hasattr(config, "get") else None
    cfg = config.get(sub) if sub else None
    if cfg is None or not hasattr(cfg, "get"):
        return
    if "weights_only" in cfg:
        cfg["weights_only"] = True
    ckpt_path = cfg.get("ckpt_path")
    if not ckpt_path or str(ckpt_path) in LIGHTNING_KEYWORDS:
        return
    path = local_checkpoint(str(ckpt_path))
    if path.is_dir():  # a save_pretrained folder (or hf:// repo): weights and config only
        from guides_pl.policies.checkpoint_io import CheckpointError

        raise CheckpointError(ckpt_path, "is a pretrained folder (weights and config, no training state), which "
                              "--ckpt_path cannot resume; start from it with --model.init_from (fit) or "
                              "--model.base_ckpt (a GUIDES fine-tune)")
    read_checkpoint(path, mmap=True)
    cfg["ckpt_path"] = str(path)


def _wandb_loggers(trainer_cfg: Any) -> list[Any]:
    loggers = trainer_cfg["logger"]
    return [lg for lg in (loggers if isinstance(loggers, list) else [loggers])
            if hasattr(lg, "get") and "WandbLogger" in str(lg.get("class_path", ""))]


def _resume_wandb_run(trainer_cfg: Any, ckpt_path: str) -> None:
    """On `--ckpt_path` resume, keep logging into the checkpoint's wandb run: Lightning creates
    the logger's run before any checkpoint hook could tell it the id."""
    from guides_pl.policies.checkpoint import wandb_run_id

    try:
        run_id = wandb_run_id(ckpt_path)
    except Exception:  # a foreign / robomimic checkpoint: Lightning reports real load errors itself
        return
    if not run_id:
        return
    from jsonargparse import Namespace

    for lg in _wandb_loggers(trainer_cfg):
        init = lg.get("init_args") or Namespace()
        if not init.get("id"):
            init["id"] = run_id
            init["resume"] = "allow"
            lg["init_args"] = init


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


class ConfigError(ValueError):
    """A --config file that is missing, malformed or has a wrong key; names the file and key."""


def config_files(argv: list[str]) -> list[str]:
    """The values of every `--config` / `-c` option, in order."""
    out = []
    for i, arg in enumerate(argv):
        if arg in ("--config", "-c") and i + 1 < len(argv):
            out.append(argv[i + 1])
        elif arg.startswith("--config="):
            out.append(arg.split("=", 1)[1])
    return out


def check_config_files(paths: list[str]) -> dict[str, Any]:
    """Fail early, naming the file, for a missing or malformed YAML; returns the parsed files."""
    import yaml

    parsed: dict[str, Any] = {}
    for path in paths:
        if not os.path.isfile(path):
            raise ConfigError(f"{path}: config file not found")
        try:
            with open(path, encoding="utf-8") as f:
                doc = yaml.safe_load(f)
        except UnicodeDecodeError as err:  # a checkpoint or an HDF5 given as a config
            raise ConfigError(f"{path}: not a YAML text file (byte {err.start} is not UTF-8)") from err
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
            raise ConfigError(f"{path}: malformed YAML{where}: {getattr(err, 'problem', err)}") from err
        if doc is not None and not isinstance(doc, dict):
            raise ConfigError(f"{path}: top level must be a mapping of config keys, got {type(doc).__name__}")
        parsed[path] = doc or {}
    return parsed


def _has_key(doc: Any, dotted: str) -> bool:
    node = doc
    for part in dotted.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, dict) and "init_args" in node and part in (node["init_args"] or {}):
            node = node["init_args"][part]
        else:
            return False
    return True


_NOISE = ("Does not validate against any of the Union subtypes", "Subtypes:", "Errors:", "Given value",
          "- Expected a <class 'NoneType'>", "- Problem with given class_path")


def failing_field(text: str) -> tuple[str, str] | None:
    """(dotted field, what is wrong) from a nested jsonargparse error, or None.

    jsonargparse reports a wrong type deep in a `class_path` config as `Parser key "data": Does
    not validate against any of the Union subtypes ... Parser key "batch_size": Expected a <class
    'int'>. Got value: abc`; the field is the chain of parser keys down to the deepest one."""
    import re

    stack: list[tuple[int, str]] = []
    last: tuple[list[str], int, str] | None = None
    lines = text.splitlines()
    for i, line in enumerate(lines):
        m = re.match(r'^(\s*)(?:- )?Parser key "([^"]+)":\s*(.*)$', line)
        if m:
            indent = len(m.group(1))
            while stack and stack[-1][0] >= indent:
                stack.pop()
            stack.append((indent, m.group(2)))
            last = ([k for _, k in stack], i, m.group(3).strip())
    if last is None:
        return None
    keys, i, rest = last
    what = rest if rest and not rest.startswith(_NOISE) else ""
    if not what:
        for line in lines[i + 1:]:
            line = line.strip()
            if line and not line.startswith(_NOISE):
                what = line.removeprefix("- ")
                break
    given = re.search(r"^\s*Given value: (.*)$", "\n".join(lines[i + 1:]), flags=re.M)
    if given and "Got value" not in what:
        what = f"{what}, got {given.group(1)[:80]}"
    return ".".join(keys), what or "invalid value"


def _from_command_line(field: str, argv: list[str], got: str | None) -> str | None:
    """The `--field=value` argument of the command line that set `field` (to `got`, if known)."""
    plain = field.replace(".init_args", "")
    for i, arg in enumerate(argv):
        flag, eq, value = arg.partition("=")
        if flag.startswith("--") and flag[2:].replace(".init_args", "") == plain:
            if not eq and i + 1 < len(argv):
                value = argv[i + 1]
            if got is None or value == got:
                return f"{flag}={value}"
    return None


def _path_in(doc: Any, plain: str) -> str | None:
    """`plain` (parser keys, e.g. data.batch_size) as written in a config file
    (data.init_args.batch_size), or None when the file does not hold it."""
    node, out = doc, []
    for part in plain.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
            out.append(part)
        elif isinstance(node, dict) and isinstance(node.get("init_args"), dict) and part in node["init_args"]:
            node = node["init_args"][part]
            out += ["init_args", part]
        else:
            return None
    return ".".join(out)


def _explain(err: Exception, parsed: dict[str, Any], argv: list[str] | None = None) -> str:
    """jsonargparse's message with the source blamed: the command-line argument that set the
    failing field, else the last config file that holds it; nested fields are named in full."""
    import re

    found = failing_field(str(err))
    if found is not None:
        field, what = found
        got = re.search(r"(?:Got value:|got) (.*)$", what)
        arg = _from_command_line(field, argv or [], got.group(1).strip() if got else None)
        if arg is not None:
            return f"command line {arg}: field {arg[2:].split('=')[0]}: {what}"
        files = [(p, _path_in(doc, field)) for p, doc in parsed.items() if _path_in(doc, field)]
        return f"{files[-1][0]}: field {files[-1][1]}: {what}" if files else f"field {field}: {what}"
    lines = [ln.strip() for ln in str(err).strip().splitlines() if ln.strip()]
    msg = " ".join(lines[:3]) if lines else repr(err)
    keys = re.findall(r"['\"]([A-Za-z_][\w.]*)['\"]", str(err))
    files = [p for p, doc in parsed.items() for k in keys if "." in k and _has_key(doc, k)]
    if not files:  # e.g. "model.init_args.lr" in the message vs "model: init_args: lr" in files
        files = [p for p, doc in parsed.items() for k in keys if _has_key(doc, k.replace(".init_args", ""))]
    return f"{files[-1]}: {msg}" if files else msg


def run_lightning_cli(argv: list[str]) -> int:
    """Run `fit|validate|test|predict`; returns the exit code (config errors exit with 2 before
    anything is written)."""
    import argparse

    try:
        parsed = check_config_files(config_files(argv))
    except ConfigError as err:
        print(f"guides-pl: error: {err}", file=sys.stderr)
        return 2
    import warnings

    import lightning.pytorch as pl

    argv = resolve_checkpoint_arg(argv)
    cli_cls = _build_cli_class()
    # We pass args explicitly (after resolving zoo: names); Lightning warns when sys.argv differs.
    warnings.filterwarnings("ignore", message=".*args parameter is intended to run from within Python.*")
    try:
        cli_cls(
            model_class=pl.LightningModule,
            datamodule_class=pl.LightningDataModule,
            subclass_mode_model=True,
            subclass_mode_data=True,
            args=argv,
            save_config_kwargs={"overwrite": True},
            auto_configure_optimizers=False,
            parser_kwargs={"exit_on_error": False},
        )
    except argparse.ArgumentError as err:
        print(f"guides-pl: error: {_explain(err, parsed, argv)}", file=sys.stderr)
        return 2
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0

