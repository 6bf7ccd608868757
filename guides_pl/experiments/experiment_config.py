"""The experiment YAML, composed and checked: repeated `--config` files (`__base__` chains),
dotted overrides (`--rollout.n_episodes 5`), type checks against the schema
(`guides_pl.experiments.experiment_schema`, parsed by jsonargparse as `fit`'s LightningCLI
parses), and every field that names code resolved through a type-checked, allow-listed path; the
runner's `ExperimentConfig` / `ArmConfig`.

Parsing keeps only what the files and the command line set (no defaults filled in): the runner's
`ExperimentConfig` holds those plain mappings, so the input digests of cached stages
(`guides_pl.experiments.cache`) are what they were before the schema existed.

Composition: `__base__: FILE` in a config names a file (relative to it) read first; later files
override earlier ones key by key (lists replace). A file given twice, or named by a `__base__`
and given again, is refused: applying it a second time would undo what came between.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from guides_pl.evaluation.rollout import RolloutConfig
from guides_pl.experiments.ablations import merged
from guides_pl.experiments.config_checks import (
    DEFAULT_EVALUATOR,
    ExperimentConfigError,
    check_code_paths,
    check_shapes,
    explain,
    known_fields,
    resolve_evaluator,
    safe_name,
    who_sets,
)
from guides_pl.experiments.diagnostics.options import ExperimentRolloutConfig
from guides_pl.experiments.experiment_schema import (
    AEMConfig,
    ArmFields,
    ExperimentFields,
    FinetuneConfig,
    ParallelArmsConfig,
    arm_parser,
    experiment_parser,
)
from guides_pl.guidance.rollout_config import GuidedRolloutConfig, InstructorOptions, OracleOptions

BASE_KEY = "__base__"


# ------------------------------------------------------------------------------------ files
def config_files(paths: list[str | Path]) -> list[Path]:
    """The files `--config` names, each preceded by the chain its `__base__` names; a file that
    comes twice (or a cycle) is refused."""
    out: list[Path] = []

    def add(path: Path, named_by: Path | None, chain: tuple[Path, ...] = ()) -> None:
        if not path.is_file():
            where = f"{named_by}: {BASE_KEY}" if named_by else "--config"
            raise ExperimentConfigError(where, f"no such file {path}")
        if path.resolve() in chain:
            raise ExperimentConfigError(named_by or path, f"{BASE_KEY}: {path} is given twice (a cycle of bases)")
        raw = read_yaml(path)
        base = raw.get(BASE_KEY) if isinstance(raw, dict) else None
        if base is not None:
            if not isinstance(base, str):
                raise ExperimentConfigError(path, f"{BASE_KEY} must be a file name, got {base!r}")
            add(path.parent / base, path, (*chain, path.resolve()))
        if any(p.resolve() == path.resolve() for p in out):
            how = f"named by {named_by}'s {BASE_KEY}" if named_by else "a --config"
            raise ExperimentConfigError(path, f"given twice (again as {how}); each file is applied once")
        out.append(path)

    for p in paths:
        add(Path(p), None)
    return out


def read_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ExperimentConfigError(path, "invalid YAML: " + " ".join(str(err).split())) from err
    except (OSError, UnicodeDecodeError) as err:
        raise ExperimentConfigError(path, f"cannot read: {err}") from err


# ---------------------------------------------------------------------------------- parsing
def compose(sources: list[tuple[str | Path, Any]], overrides: list[str] | None = None) -> dict[str, Any]:
    """The mappings of `sources` ((name, parsed YAML) in order) and the dotted `overrides`
    (`["--rollout.n_episodes", "5"]`) composed and type-checked by jsonargparse (later ones
    override earlier ones; a file may leave out what a later one completes, such as `data`'s
    `paths`); only what they set."""
    from jsonargparse import ArgumentError

    args: list[str] = []
    given: list[tuple[str | Path, dict[str, Any]]] = []
    for where, raw in sources:
        if raw is None:
            continue
        if not isinstance(raw, dict):
            raise ExperimentConfigError(where, f"the experiment config must be a mapping, got {type(raw).__name__}")
        raw = {k: v for k, v in raw.items() if k != BASE_KEY}
        check_shapes(raw, ExperimentFields, where, "")
        check_code_paths(raw, where)
        if isinstance(raw.get("data"), dict) and "class_path" not in raw["data"] and not any(
                isinstance(r.get("data"), dict) and "class_path" in r["data"] for _, r in given):
            raise ExperimentConfigError(where, "data.class_path: missing (a LightningDataModule, with init_args)")
        given.append((where, raw))
        # the mapping as YAML text, which jsonargparse reads back with the same safe loader
        args += ["--config", yaml.safe_dump(raw, allow_unicode=False, default_flow_style=True, width=1 << 20)]
    overrides = list(overrides or [])
    parser = experiment_parser()
    try:
        ns = parser.parse_args(args + overrides, defaults=False)
    except (ArgumentError, TypeError, ValueError) as err:
        dotted, reason = explain(str(err), given, lambda arm: arm_parser().parse_object(arm, defaults=False))
        where = who_sets(dotted, given, overrides) or ("command line" if overrides else (given[-1][0] if given else "config"))
        known = known_fields(dotted, ExperimentFields) if reason.startswith("unknown field") else None
        hint = f"; known: {', '.join(known)}" if known else ""
        raise ExperimentConfigError(where, f"{dotted}: {reason}{hint}") from err
    out = {k: v for k, v in ns.as_dict().items() if k != "config"}
    if isinstance(out.get("arms"), list):  # list items come back as {class_path: ArmFields, init_args: ...}
        out["arms"] = [a.get("init_args", a) if isinstance(a, dict) and str(a.get("class_path", "")).endswith(
            "ArmFields") else a for a in out["arms"]]
    if overrides:
        check_shapes(out, ExperimentFields, "command line", "")
        check_code_paths(out, "command line")
    return out


# ---------------------------------------------------------------------------------- runtime
@dataclass
class ArmConfig:
    """One arm as the runner uses it: its sections are the mappings the config set."""

    name: str
    kind: str = "finetune"
    guidance: str = "aem"
    finetune: dict[str, Any] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    train_from: str | None = None
    match_epochs: str | None = None
    rollout: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    @property
    def trains(self) -> bool:
        return self.kind == "finetune" and self.train_from is None


@dataclass
class ExperimentConfig:
    """A parsed, validated experiment (`load_experiment`); sections hold what the config set."""

    name: str
    base_ckpt: str
    data: dict[str, Any]
    arms: list[ArmConfig]
    finetune: dict[str, Any] = field(default_factory=dict)
    trainer: dict[str, Any] = field(default_factory=dict)
    seeds: list[int] = field(default_factory=lambda: [0])
    rollout: dict[str, Any] = field(default_factory=dict)
    rollout_policy: dict[str, Any] = field(default_factory=dict)
    output_dir: str = "runs/experiments"
    evaluator: str = DEFAULT_EVALUATOR
    description: str = ""
    purpose: str = "test"
    #: `parallel_arms:` (the stages as Ray tasks), checked with the other ranges
    parallel_arms: ParallelArmsConfig = field(default_factory=ParallelArmsConfig)
    source: str = "<dict>"
    #: the composed config as the files and the command line set it (`--print_config`)
    composed: dict[str, Any] = field(default_factory=dict, repr=False)

    def arm(self, name: str) -> ArmConfig:
        for a in self.arms:
            if a.name == name:
                return a
        raise KeyError(name)

    @property
    def data_paths(self) -> list[str]:
        paths = self.data.get("init_args", {}).get("paths", [])
        return [paths] if isinstance(paths, str) else list(paths)


def load_experiment(configs: list[str | Path], overrides: list[str] | None = None) -> ExperimentConfig:
    """The experiment the `--config` files (each after the `__base__` chain it names) and the
    dotted `overrides` describe, validated; errors are `ExperimentConfigError` (one line)."""
    files = config_files(configs)
    if not files:
        raise ExperimentConfigError("command line", "--config names no experiment file")
    sources = [(f, read_yaml(f)) for f in files]
    raw = compose(sources, overrides)
    try:
        return validate(raw, files[-1], default_name=files[-1].stem)
    except ExperimentConfigError as err:  # name the file (or the command line) that set the field
        where = who_sets(err.message.split(":", 1)[0], sources, overrides or ())
        if where is None or where == err.where:
            raise
        raise ExperimentConfigError(where, err.message) from err


def parse_experiment_config(raw: Any, source: str | Path = "<dict>") -> ExperimentConfig:
    """An experiment from one mapping (as one config file would give it)."""
    return validate(compose([(source, raw)]), source, default_name=Path(str(source)).stem)


def validate(raw: dict[str, Any], source: str | Path, default_name: str) -> ExperimentConfig:
    """The runner's `ExperimentConfig` from a composed, type-checked mapping: what types cannot
    say (references between arms, ranges, folder names, the evaluator) is checked here."""
    from guides_pl.experiments.ablations import apply_ablation

    for key in ("base_ckpt", "data", "arms"):
        if raw.get(key) in (None, [], {}):
            raise ExperimentConfigError(source, f"{key}: missing" + (" (at least one arm)" if key == "arms" else ""))
    if not raw["data"].get("class_path"):
        raise ExperimentConfigError(source, "data.class_path: missing (a LightningDataModule, with init_args)")
    if "seeds" in raw and not raw["seeds"]:
        raise ExperimentConfigError(source, "seeds: empty (give at least one training seed)")
    name = safe_name(raw.get("name") or default_name, source, "name")
    arms = []
    for i, a in enumerate(raw["arms"]):
        try:
            a = apply_ablation(a)
        except ValueError as err:
            raise ExperimentConfigError(source, f"arms[{i}].ablation: {err}") from err
        safe_name(a["name"], source, f"arms[{i}].name")
        if a.get("data"):
            _check_arm_data(raw["data"], a["data"], source, f"arms[{i}]")
        else:
            a.pop("data", None)
        arms.append(ArmConfig(**{k: v for k, v in a.items() if k not in ("ablation", "reference")}))
    names = [a.name for a in arms]
    if len(set(names)) != len(names):
        raise ExperimentConfigError(source, f"arms: names must be unique, got {names}")
    for i, arm in enumerate(arms):
        for ref_field in ("train_from", "match_epochs"):
            ref = getattr(arm, ref_field)
            if ref is not None and (ref not in names or not arms[names.index(ref)].trains):
                raise ExperimentConfigError(source, f"arms[{i}].{ref_field}={ref!r} is not a training arm of this experiment")
    cfg = ExperimentConfig(
        name=name, base_ckpt=str(raw["base_ckpt"]), data=raw["data"], arms=arms, finetune=raw.get("finetune") or {},
        trainer=raw.get("trainer") or {}, seeds=list(raw.get("seeds", [0])), rollout=raw.get("rollout") or {},
        rollout_policy=raw.get("rollout_policy") or {}, output_dir=str(raw.get("output_dir", "runs/experiments")),
        evaluator=str(raw.get("evaluator", DEFAULT_EVALUATOR)), description=str(raw.get("description", "")),
        purpose=str(raw.get("purpose", "test")), parallel_arms=ParallelArmsConfig(**(raw.get("parallel_arms") or {})),
        source=str(source), composed=raw)
    _check_ranges(cfg, source)
    resolve_evaluator(cfg.evaluator, source)
    return cfg


def _check_arm_data(shared: dict[str, Any], own: dict[str, Any], source: str | Path, at: str) -> None:
    """An arm's `data` override, checked as the data module spec it makes with the shared one."""
    from jsonargparse import ArgumentError

    check_code_paths(own, source, f"{at}.data")
    try:
        experiment_parser().parse_object({"data": merged(shared, own)}, defaults=False)
    except (ArgumentError, TypeError, ValueError) as err:
        dotted, reason = explain(str(err))
        raise ExperimentConfigError(source, f"{at}.{dotted}: {reason}") from err


#: (section, option, lowest allowed, highest allowed)
_RANGES = (("rollout", "n_episodes", 1, None), ("rollout", "horizon", 1, None), ("rollout", "n_workers", 0, None),
           ("rollout", "max_attempts", 1, None), ("rollout", "video_episodes", 0, None),
           ("finetune", "min_epochs", 1, None), ("finetune", "mixed_p", 0, 1), ("finetune", "lr", 0, None),
           ("rollout_policy", "corrupt_p", 0, 1), ("rollout_policy", "agreement_every", 1, None),
           ("rollout_policy", "image_size", 1, None))


def _check_ranges(cfg: ExperimentConfig, source: str | Path) -> None:
    sections: list[tuple[str, dict[str, Any]]] = [("rollout", cfg.rollout), ("finetune", cfg.finetune),
                                                  ("rollout_policy", cfg.rollout_policy)]
    for i, arm in enumerate(cfg.arms):
        sections += [(f"arms[{i}].finetune", arm.finetune), (f"arms[{i}].rollout", arm.rollout)]
    for where, values in sections:
        kind = where.rsplit(".", 1)[-1].replace("rollout", "rollout_policy") if where.startswith("arms") else where
        for section, key, lo, hi in _RANGES:
            v = values.get(key)
            if section != kind or v is None:
                continue
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                span = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
                raise ExperimentConfigError(source, f"{where}.{key}: must be {span}, got {v!r}")
    par = cfg.parallel_arms
    if par.cpus <= 0 or par.gpus < 0:
        raise ExperimentConfigError(source, f"parallel_arms: cpus must be > 0 and gpus >= 0, got "
                                            f"cpus={par.cpus:g}, gpus={par.gpus:g}")
    if par.enabled and cfg.rollout.get("backend", "local") != "ray":
        raise ExperimentConfigError(source, "parallel_arms.enabled: arms run as Ray tasks; it needs rollout.backend ray")
    from guides_pl.experiments.selection import reaches_test_range, selection_overlap

    check = reaches_test_range if cfg.purpose == "selection" else selection_overlap
    if (clash := check(cfg.rollout.get("seed"), cfg.rollout.get("n_episodes"))) is not None:
        raise ExperimentConfigError(source, f"rollout.seed: {clash}")
    for i, arm in enumerate(cfg.arms):
        opts = {**cfg.rollout_policy, **arm.rollout}
        if opts.get("source") == "fixed" and not opts.get("instruction"):
            raise ExperimentConfigError(source, f"arms[{i}].rollout.instruction: source 'fixed' needs the text to give")
        if opts.get("reflector") and opts.get("source", "instructor") != "instructor":
            raise ExperimentConfigError(source, f"arms[{i}].rollout.reflector: the Reflector refines Instructor "
                                                f"answers; source must be 'instructor', got {opts['source']!r}")
        if opts.get("rewrite"):  # patterns and replacements checked now, not at an episode's first query
            from guides_pl.experiments.diagnostics.rewrite import RewriteRuleError, compile_rules

            try:
                compile_rules(opts["rewrite"], option=f"arms[{i}].rollout.rewrite")
            except RewriteRuleError as err:
                raise ExperimentConfigError(source, str(err)) from err



def missing_inputs(cfg: ExperimentConfig) -> list[str]:
    """The input files the experiment names that are not there (`--dry-run` reports them): the
    base checkpoint, the data files, and each arm's Instructor checkpoint; `zoo:NAME` is fetched
    when used, so it is not checked here. Checkpoints that arms train are not inputs."""
    from guides_pl.zoo.resolve import is_zoo_ref

    def gone(value: Any) -> bool:
        return isinstance(value, str) and bool(value) and not is_zoo_ref(value) and not Path(value).exists()

    out = [f"base_ckpt: no such file {cfg.base_ckpt}"] if gone(cfg.base_ckpt) else []
    out += [f"data.init_args.paths: no such file {p}" for p in cfg.data_paths if gone(p)]
    for i, arm in enumerate(cfg.arms):
        if arm.kind == "base":
            continue
        opts = merged(cfg.rollout_policy, arm.rollout)
        ckpt = (opts.get("instructor") or {}).get("checkpoint")
        if opts.get("source", "instructor") == "instructor" and gone(ckpt):
            out.append(f"arms[{i}].rollout.instructor.checkpoint ({arm.name}): no such folder {ckpt}")
    return out

__all__ = ["AEMConfig", "ArmConfig", "ArmFields", "ExperimentConfig", "ExperimentConfigError", "ExperimentFields",
           "ExperimentRolloutConfig", "FinetuneConfig", "GuidedRolloutConfig", "InstructorOptions", "OracleOptions",
           "RolloutConfig", "compose", "config_files", "experiment_parser", "load_experiment", "missing_inputs",
           "parse_experiment_config"]
