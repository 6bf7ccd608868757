"""`guides-pl experiment`'s config system: jsonargparse composition (`__base__`, repeated
`--config`, dotted overrides, `--print_config`), one-line errors that name the file and the full
dotted field (exit 2, before any work), and fields that name code resolved only through the
allow-listed, type-checked path."""

from __future__ import annotations

import dataclasses
import inspect
import typing
from pathlib import Path

import pytest
import yaml

from guides_pl.cli import main as cli_main
from guides_pl.experiments.experiment_config import (
    AEMConfig,
    ExperimentConfigError,
    FinetuneConfig,
    load_experiment,
    parse_experiment_config,
)

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "configs" / "experiments"
DATA = {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": "d.hdf5"}}
GOOD = {"name": "t", "base_ckpt": "b.ckpt", "data": DATA, "rollout": {"n_episodes": 2, "horizon": 10},
        "arms": [{"name": "control", "guidance": "none"}, {"name": "guides"},
                 {"name": "oracle", "train_from": "guides", "rollout": {"source": "expert_oracle"}}]}


def _write(path: Path, doc: object) -> Path:
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = cli_main(["experiment", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line_error(rc: int, err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("INFO", "WARNING"))]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_print_config_shows_the_headline_stack_composed_with_its_base(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = _run(capsys, "--print_config", "--config", str(EXPERIMENTS / "headline_stack.yaml"))
    doc = yaml.safe_load(out)
    assert rc == 0 and doc["name"] == "headline_stack" and "__base__" not in doc
    # from headline_base.yaml
    assert doc["trainer"]["accelerator"] == "cpu" and doc["finetune"]["aem"] == {"d_aem": 8, "n_heads": 2}
    assert doc["data"]["init_args"]["frame_stack"] == 10 and doc["rollout_policy"]["oracle"]["every_step"] is False
    # the stack's own, merged key by key into the base's sections
    assert doc["rollout"] == {**doc["rollout"], "horizon": 300, "n_episodes": 50}
    assert doc["finetune"]["min_epochs"] == 10 and doc["data"]["init_args"]["paths"] == "data/stackn80_img.hdf5"
    assert {"base", "control", "guides"} <= {a["name"] for a in doc["arms"]}


def test_later_configs_and_dotted_options_override(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first = _write(tmp_path / "a.yaml", GOOD)
    second = _write(tmp_path / "b.yaml", {"rollout": {"horizon": 20}, "finetune": {"aem": {"d_aem": 4}}})
    rc, out, _ = _run(capsys, "--print_config", "--config", str(first), "--config", str(second),
                      "--rollout.n_episodes", "5", "--finetune.aem.n_heads", "2")
    doc = yaml.safe_load(out)
    assert rc == 0 and doc["rollout"] == {"n_episodes": 5, "horizon": 20}
    assert doc["finetune"] == {"aem": {"d_aem": 4, "n_heads": 2}}
    cfg = load_experiment([first, second], ["--seeds", "[3, 4]"])
    assert cfg.seeds == [3, 4] and cfg.rollout == {"n_episodes": 2, "horizon": 20} and cfg.name == "t"


def test_a_config_given_twice_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Applied a second time, a file would silently undo what the files between set."""
    first = _write(tmp_path / "a.yaml", GOOD)
    rc, _, err = _run(capsys, "--dry-run", "--config", str(first), "--config", str(first))
    assert "a.yaml: given twice" in _one_line_error(rc, err)
    rc, _, err = _run(capsys, "--dry-run", "--config", str(EXPERIMENTS / "headline_base.yaml"),
                      "--config", str(EXPERIMENTS / "headline_stack.yaml"))
    assert "headline_base.yaml: given twice (again as named by" in _one_line_error(rc, err)
    loop = _write(tmp_path / "loop.yaml", {"__base__": "loop.yaml", **GOOD})
    assert "given twice" in _one_line_error(*_run(capsys, "--dry-run", "--config", str(loop))[::2])


@pytest.mark.parametrize(("patch", "field"), [
    ({"seed": 1}, "seed: unknown field"),
    ({"finetune": {"aem": {"use_taks": False}}}, "finetune.aem.use_taks: unknown field"),
    ({"finetune": {"lrr": 1.0}}, "finetune.lrr: unknown field"),
    ({"trainer": {"max_epoch": 3}}, "trainer.max_epoch: unknown field"),
    ({"rollout": {"n_episode": 3}}, "rollout.n_episode: unknown field"),
    ({"rollout_policy": {"oracle": {"every": 1}}}, "rollout_policy.oracle.every: unknown field"),
    ({"data": {**DATA, "init_args": {"paths": "d.hdf5", "batchsize": 3}}}, "data.init_args.batchsize: unknown field"),
    ({"arms": [{"name": "guides"}, {"name": "x", "train_from": "guides", "rollout": {"sorce": "random"}}]},
     "arms[1].rollout.sorce: unknown field (arm 'x')"),
    ({"arms": [{"name": "guides", "finetune": {"aem": {"x": 1}}}]}, "arms[0].finetune.aem.x: unknown field (arm 'guides')"),
    ({"arms": [{"name": "guides", "data": {"init_args": {"batchsize": 3}}}]},
     "arms[0].data.init_args.batchsize: unknown field"),
    ({"arms": [{"name": "guides", "data": {"class_path": "os.system"}}]}, "arms[0].data.class_path: 'os.system'"),
    ({"arms": 3}, "arms: Expected a <class 'list'>. Got value: 3"),
    ({"seeds": ["a"]}, "seeds: Expected a <class 'int'>. Got value: a"),
    ({"finetune": [1, 2]}, "finetune: expected a mapping of FinetuneConfig fields, got [1, 2]"),
    ({"arms": [{"name": "guides", "rollout": [1]}]}, "arms[0].rollout: expected a mapping of ExperimentRolloutConfig"),
    ({"rollout": {"n_episodes": "many"}}, "rollout.n_episodes: Expected a <class 'int'>. Got value: many"),
    ({"arms": [{"name": "guides"}, {"name": "t", "train_from": "guides", "rollout": {"source": "telepathy"}}]},
     "arms[1].rollout.source: Expected a typing.Literal"),
    ({"rollout": {"n_episodes": -3}}, "rollout.n_episodes: must be >= 1, got -3"),
    ({"rollout": {"horizon": 0}}, "rollout.horizon: must be >= 1, got 0"),
    ({"seeds": []}, "seeds: empty"),
    ({"arms": []}, "arms: missing (at least one arm)"),
    ({"arms": [{"name": "guides", "rollout": {"corrupt_p": 2.0}}]}, "arms[0].rollout.corrupt_p: must be in [0, 1]"),
    ({"arms": [{"name": "guides", "rollout": {"source": "fixed"}}]}, "arms[0].rollout.instruction: source 'fixed' needs"),
    ({"name": "../../x"}, "name: '../../x' must be a plain folder name"),
    ({"arms": [{"name": "../escape"}]}, "arms[0].name: '../escape' must be a plain folder name"),
    # a table measured on the episodes where E and tau are chosen (issue 30: selection apart from testing)
    ({"rollout": {"n_episodes": 20, "horizon": 10, "seed": 1990}}, "rollout.seed: episodes 1990-2009 reach the selection"),
    # ... and a selection run (it chooses a recipe or a rate) on the reported episodes
    ({"purpose": "selection", "rollout": {"n_episodes": 20, "horizon": 10, "seed": 6990}},
     "rollout.seed: episodes 6990-7009 reach the test range"),
    ({"purpose": "tuning"}, "purpose"),
])
def test_bad_fields_fail_on_one_line_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                     patch: dict, field: str) -> None:
    """Each of these printed a 0% table with exit 0, a traceback, or (`name: ../../x`) wrote
    outside output_dir; `--dry-run` let them all through."""
    path = _write(tmp_path / "exp.yaml", {**GOOD, **patch, "output_dir": str(tmp_path / "runs")})
    line = _one_line_error(*_run(capsys, "--dry-run", "--config", str(path))[::2])
    assert line.startswith(f"guides-pl experiment: {path}: {field}"), line
    assert not (tmp_path / "runs").exists() and not (tmp_path / "x").exists()


def test_a_selection_run_may_use_the_selection_seeds() -> None:
    """`purpose: selection` is how a recipe is chosen on episodes 2000+ (issue 30, item 3)."""
    raw = {**GOOD, "purpose": "selection", "rollout": {"n_episodes": 20, "horizon": 10, "seed": 2000}}
    assert parse_experiment_config(raw).purpose == "selection"
    with pytest.raises(ExperimentConfigError, match="reach the selection range"):
        parse_experiment_config({**raw, "purpose": "test"})


def test_a_dotted_option_is_checked_and_blamed_on_the_command_line(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path / "exp.yaml", GOOD)
    for argv, field in ((["--rollout.n_episodes", "-5"], "rollout.n_episodes: must be >= 1"),
                        (["--rollout.bogus", "1"], "rollout.bogus: unknown field"),
                        (["--episodes", "0"], "rollout.n_episodes: must be >= 1"),
                        (["--seeds", "a"], "seeds: Expected a <class 'int'>")):
        line = _one_line_error(*_run(capsys, "--dry-run", "--config", str(path), *argv)[::2])
        assert line.startswith(f"guides-pl experiment: command line: {field}"), line


@pytest.mark.parametrize(("patch", "field"), [
    ({"data": {"class_path": "os.system", "init_args": {"command": "touch {marker}"}}}, "data.class_path: 'os.system'"),
    ({"data": {"class_path": "guides_pl.experiments.experiment_config.FinetuneConfig"}}, "data: "),
    ({"trainer": {"logger": {"class_path": "subprocess.Popen", "init_args": {"args": "touch {marker}"}}}},
     "trainer.logger.class_path: 'subprocess.Popen'"),
    ({"evaluator": "os:system"}, "evaluator: 'os:system' must be 'guides_pl.<module>:<function>'"),
    ({"evaluator": "guides_pl.experiments.experiment_report:format_markdown"}, "evaluator: "),
])
def test_fields_that_name_code_are_allow_listed_and_type_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                 patch: dict, field: str) -> None:
    """`data.class_path: os.system` (and `evaluator: os:system`) was imported and called."""
    marker = tmp_path / "ran"
    text = yaml.safe_dump({**GOOD, **patch}).replace("{marker}", str(marker))
    path = tmp_path / "exp.yaml"
    path.write_text(text)
    line = _one_line_error(*_run(capsys, "--dry-run", "--config", str(path))[::2])
    assert line.startswith(f"guides-pl experiment: {path}: {field}"), line
    assert not marker.exists()


def test_shipped_configs_parse_unchanged_by_the_schema() -> None:
    """What the runner gets is what the files set (nothing filled in), so the digests of cached
    arms stay valid: a composed headline config equals its base and its own file merged."""
    from guides_pl.experiments.ablations import merged

    for task in ("lift", "can", "stack"):
        own = yaml.safe_load((EXPERIMENTS / f"headline_{task}.yaml").read_text())
        base = yaml.safe_load((EXPERIMENTS / own.pop("__base__")).read_text())
        cfg = load_experiment([EXPERIMENTS / f"headline_{task}.yaml"])
        assert cfg.composed == merged(base, own)
    cfg = parse_experiment_config(yaml.safe_load((EXPERIMENTS / "lift_guides_vs_control.yaml").read_text()), "lift.yaml")
    assert cfg.rollout_policy["clip_model"] is None and "record_oracle_agreement" not in cfg.rollout_policy


def test_the_schema_follows_the_classes_it_describes() -> None:
    """FinetuneConfig / AEMConfig / GuidedRolloutConfig / ExperimentRolloutConfig mirror
    GuidanceFinetune, AEM_DEFAULTS, the method's from_spec and the experiment builders: a new
    argument there must be added here (or the config refuses it)."""
    from guides_pl.experiments.diagnostics import builder
    from guides_pl.experiments.diagnostics.options import ExperimentRolloutConfig
    from guides_pl.guidance import rollout_policy
    from guides_pl.guidance.finetune import AEM_DEFAULTS, GuidanceFinetune
    from guides_pl.guidance.rollout_config import GuidedRolloutConfig, SourceName

    set_by_runner = {"self", "base_ckpt", "guidance", "schedule_override", "_base"}
    params = set(inspect.signature(GuidanceFinetune.__init__).parameters) - set_by_runner
    assert {f.name for f in dataclasses.fields(FinetuneConfig)} == params
    assert dataclasses.asdict(AEMConfig()) == AEM_DEFAULTS
    spec = set(inspect.signature(rollout_policy.from_spec).parameters) - {"checkpoint"}
    assert {f.name for f in dataclasses.fields(GuidedRolloutConfig)} == spec
    diagnostics = set(inspect.signature(builder.reflective).parameters) - {"checkpoint", "options"}
    assert set(inspect.signature(builder.guided).parameters) - {"checkpoint", "options"} == diagnostics - {"reflector"}
    assert {f.name for f in dataclasses.fields(ExperimentRolloutConfig)} == spec | diagnostics
    assert typing.get_args(SourceName) == (*rollout_policy.SOURCES, *rollout_policy.SOURCE_ALIASES)


def test_parse_errors_are_experiment_config_errors() -> None:
    with pytest.raises(ExperimentConfigError, match=r"^exp.yaml: the experiment config must be a mapping"):
        parse_experiment_config([1, 2], "exp.yaml")
    with pytest.raises(ExperimentConfigError, match=r"data.class_path: missing"):
        parse_experiment_config({**GOOD, "data": {"init_args": {"paths": "x"}}}, "exp.yaml")



@pytest.mark.parametrize(("parallel", "rollout", "message"), [
    ({"enabled": True, "cpus": 0}, {"backend": "ray"}, "parallel_arms: cpus must be > 0 and gpus >= 0, got cpus=0, gpus=0"),
    ({"cpus": 1, "gpus": -1}, {}, "parallel_arms: cpus must be > 0 and gpus >= 0, got cpus=1, gpus=-1"),
    ({"enabled": True}, {}, "parallel_arms.enabled: arms run as Ray tasks; it needs rollout.backend ray"),
])
def test_parallel_arms_are_parsed_and_checked_when_the_config_loads(parallel: dict, rollout: dict,
                                                                      message: str) -> None:
    raw = {**GOOD, "rollout": {**GOOD["rollout"], **rollout}, "parallel_arms": parallel}
    with pytest.raises(ExperimentConfigError, match=message.replace(".", r"\.")):
        parse_experiment_config(raw, "exp.yaml")
    ok = parse_experiment_config({**GOOD, "rollout": {**GOOD["rollout"], "backend": "ray"},
                                  "parallel_arms": {"enabled": True, "cpus": 2}}, "exp.yaml")
    assert (ok.parallel_arms.enabled, ok.parallel_arms.cpus, ok.parallel_arms.gpus) == (True, 2, 0.0)
    assert parse_experiment_config(GOOD, "exp.yaml").parallel_arms.enabled is False


SHIPPED = sorted(p for p in EXPERIMENTS.glob("*.yaml") if not p.stem.endswith("_base"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_a_printed_config_is_a_config_of_the_same_experiment(path: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """`--print_config`'s output, saved, runs the same experiment (no `__base__` left to follow)."""
    rc, out, _ = _run(capsys, "--print_config", "--config", str(path))
    assert rc == 0
    saved = tmp_path / "printed.yaml"
    saved.write_text(out)
    assert load_experiment([saved]).composed == load_experiment([path]).composed


def test_a_bad_config_stops_before_any_work_without_dry_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = {**GOOD, "output_dir": str(tmp_path / "runs"),
           "arms": [{"name": "guides"}, {"name": "t", "train_from": "guides", "rollout": {"source": "telepathy"}}]}
    line = _one_line_error(*_run(capsys, "--config", str(_write(tmp_path / "exp.yaml", bad)))[::2])
    assert "arms[1].rollout.source" in line and "telepathy" in line
    assert not (tmp_path / "runs").exists()


def test_dry_run_names_the_missing_inputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`--dry-run` passed a config whose base checkpoint, data or Instructor were not there: the
    run then stopped on them after the imports (or hours in, at the first rollout)."""
    doc = {**GOOD, "base_ckpt": str(tmp_path / "none.ckpt"), "data": {**DATA, "init_args": {"paths": str(tmp_path / "x.hdf5")}},
           "rollout_policy": {"instructor": {"checkpoint": str(tmp_path / "no_instructor")}}}
    line = _one_line_error(*_run(capsys, "--dry-run", "--config", str(_write(tmp_path / "exp.yaml", doc)))[::2])
    assert "base_ckpt: no such file" in line and "data.init_args.paths: no such file" in line
    assert "arms[1].rollout.instructor.checkpoint (guides): no such folder" in line
    assert "arms[0]" in line and "arms[2]" not in line  # the oracle arm asks no Instructor
    for name in ("none.ckpt", "x.hdf5", "no_instructor/config.json"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("")
    rc, out, _ = _run(capsys, "--dry-run", "--config", str(tmp_path / "exp.yaml"))
    assert rc == 0 and "experiment t:" in out
