"""The experiment runner: shipped configs parse, ablations expand, the table is built and written;
one slow end-to-end run (train control + GUIDES, roll out base/control/GUIDES/oracle)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from payloads import control_experiment

from guides_pl.experiments.experiment import (
    ExperimentConfigError,
    load_experiment_config,
    parse_experiment_config,
)
from guides_pl.experiments.experiment_report import (
    build_report,
    format_markdown,
    wilson_interval,
    write_report,
)
from guides_pl.guidance.rollout_policy import SOURCES

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "configs" / "experiments").glob("*_guides_vs_control.yaml"))

# a data module spec the config parser accepts (the file is never opened by these tests)
DATA = {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": "d.hdf5"}}


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_configs_have_both_arms_and_every_ablation(path: Path) -> None:
    cfg = load_experiment_config(path)
    arms = {a.name: a for a in cfg.arms}
    assert arms["control"].guidance == "none" and arms["guides"].guidance == "aem"
    # the seed's control continues the base run; control_frozen has GUIDES' trainable parameters
    assert arms["control"].finetune == {"trainable": "all", "optimizer": "base"}
    assert arms["control_frozen"].guidance == "none" and arms["control_frozen"].finetune == {} and arms["control_frozen"].trains
    other = {a.finetune.get("inject_at") for a in cfg.arms if a.guidance == "aem" and a.trains} - {None}
    assert other in ({"tokens"}, {"film"})
    assert arms["random_guidance"].train_from == "guides" and arms["random_guidance"].rollout["source"] == "random"
    assert arms["no_task"].finetune["aem"]["use_task"] is False and arms["no_task"].trains
    zs = arms["zero_shot_instructor"].rollout
    assert zs["instructor"]["zero_shot"] is True and zs["source"] == "instructor"
    assert arms["oracle"].rollout == {"source": "demo_oracle", "tau_sim": 1.0}
    assert len(SHIPPED) >= 3


# `*_base.yaml` files are what several experiments share (named by their `__base__`), not experiments
ALL_SHIPPED = sorted(p for p in (ROOT / "configs" / "experiments").glob("*.yaml") if not p.stem.endswith("_base"))


@pytest.mark.parametrize("path", ALL_SHIPPED, ids=[p.stem for p in ALL_SHIPPED])
def test_every_shipped_experiment_config_parses(path: Path) -> None:
    """The headline configs too (their runs take hours, so nothing else reads them in the suite)."""
    cfg = load_experiment_config(path)
    names = [a.name for a in cfg.arms]
    assert len(names) == len(set(names)) and any(a.guidance == "aem" and a.trains for a in cfg.arms)
    # a table (not a selection run, not a contrast beside another table) has both arms of the comparison
    if cfg.purpose == "test" and not path.stem.endswith("_contrast"):
        assert "control" in names and "guides" in names, names
    for arm in cfg.arms:  # an instruction-source override names a source the rollout policy knows
        source = arm.rollout.get("source", cfg.rollout_policy.get("source"))
        assert source is None or source in SOURCES, (arm.name, source)


def test_config_errors_name_the_file_and_field(tmp_path: Path) -> None:
    base = {"base_ckpt": "b.ckpt", "data": DATA, "arms": [{"name": "guides"}]}
    with pytest.raises(ExperimentConfigError, match="^exp.yaml: seed: unknown field; known: name, description, purpose, base_ckpt"):
        parse_experiment_config({**base, "seed": 1}, "exp.yaml")
    with pytest.raises(ExperimentConfigError, match="arms\\[1\\].train_from='nope'"):
        parse_experiment_config({**base, "arms": [{"name": "guides"}, {"name": "r", "train_from": "nope"}]}, "exp.yaml")
    with pytest.raises(ExperimentConfigError, match="arms\\[0\\].ablation"):
        parse_experiment_config({**base, "arms": [{"name": "a", "ablation": "dropout"}]}, "exp.yaml")
    with pytest.raises(ExperimentConfigError, match="exp.yaml: base_ckpt: missing"):
        parse_experiment_config({"data": DATA, "arms": [{"name": "guides"}]}, "exp.yaml")
    with pytest.raises(ExperimentConfigError, match="no such file"):
        load_experiment_config(tmp_path / "none.yaml")


def test_report_pools_seeds_with_wilson_intervals(tmp_path: Path) -> None:
    cfg = parse_experiment_config({"name": "t", "base_ckpt": "b.ckpt", "data": DATA,
                                   "seeds": [0, 1], "rollout": {"n_episodes": 10},
                                   "arms": [{"name": "control", "guidance": "none"}, {"name": "guides"}]})

    def rec(succ: int, qr: float | None) -> dict:
        summary = {"successes": succ, "episodes": 10, "success_rate": succ / 10, "time_per_step_ms": {"instructor": 1.5}}
        if qr is not None:
            summary["guidance"] = {"query_rate": qr}
        sched = {"epochs": 5, "rule": "pac"}
        return {"rollouts": {"summary": summary}, "schedule": sched, "eta_params": 100, "theta_params": 10_000,
                "train_time_s": 2.0}

    records = {"control": {0: rec(3, None), 1: rec(5, None)}, "guides": {0: rec(6, 0.2), 1: rec(8, 0.4)}}
    report = build_report(cfg, cfg.arms, records)
    control, guides = report["rows"]
    assert (control["successes"], control["episodes"], control["eta_params"]) == (8, 20, 0)
    assert guides["success_rate"] == pytest.approx(0.7) and guides["query_rate"] == pytest.approx(0.3)
    assert guides["success_ci95"] == pytest.approx(list(wilson_interval(14, 20)))
    assert guides["eta_ratio"] == pytest.approx(0.01)
    lo, hi = wilson_interval(14, 20)
    assert 0.45 < lo < 0.7 < hi < 0.9
    # An arm with no rollouts yet has no interval (nan), not the uninformative [0, 1].
    empty = build_report(cfg, cfg.arms, {"control": {}, "guides": records["guides"]})["rows"][0]
    assert empty["episodes"] == 0 and all(math.isnan(x) for x in empty["success_ci95"])
    md = format_markdown(report)
    assert "| guides | 20 | 70.0 |" in md and "| control | 20 | 40.0 |" in md
    paths = write_report(report, tmp_path)
    assert json.loads(paths["json"].read_text())["rows"][1]["successes"] == 14
    assert paths["png"].read_bytes()[:4] == b"\x89PNG"
    assert not math.isnan(report["rows"][0]["train_time_s"])


def test_report_records_the_base_checkpoints_bytes(tmp_path: Path) -> None:
    """results.json names the base by sha256 beside its path (combining files of one experiment
    compares the bytes); a base that is not there has none."""
    import hashlib

    base = tmp_path / "base.ckpt"
    base.write_bytes(b"a base checkpoint's bytes")
    cfg = parse_experiment_config({"name": "t", "base_ckpt": str(base), "data": DATA, "arms": [{"name": "guides"}]})
    assert build_report(cfg, cfg.arms, {"guides": {}})["base_ckpt_sha256"] == hashlib.sha256(base.read_bytes()).hexdigest()
    cfg = parse_experiment_config({"name": "t", "base_ckpt": str(tmp_path / "gone.ckpt"), "data": DATA,
                                   "arms": [{"name": "guides"}]})
    assert build_report(cfg, cfg.arms, {"guides": {}})["base_ckpt_sha256"] is None


@pytest.mark.slow
def test_experiment_end_to_end(lift_hdf5: Path, tmp_path: Path) -> None:
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.experiments.runner import run_experiment
    from guides_pl.instructor.label_cli import main as label_main
    from guides_pl.policies.lightning_modules import BCTransformerModule

    data = tmp_path / "lift.hdf5"
    shutil.copy(lift_hdf5, data)
    assert label_main(["--data", str(data)]) == 0
    base = BCTransformerModule(config={"embed_dim": 32, "num_layers": 1, "num_heads": 2, "context_length": 4},
                               epoch_every_n_steps=2)
    t = pl.Trainer(max_epochs=2, accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False)
    t.fit(base, RobomimicDataModule(str(data), frame_stack=4, batch_size=16, train_filter_key=None, valid_filter_key=None))
    t.save_checkpoint(str(tmp_path / "base.ckpt"))
    cfg = parse_experiment_config({
        "name": "e2e", "base_ckpt": str(tmp_path / "base.ckpt"), "output_dir": str(tmp_path / "runs"),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                 "init_args": {"paths": str(data), "frame_stack": 4, "batch_size": 16, "train_filter_key": None,
                               "valid_filter_key": None}},
        "finetune": {"aem": {"d_aem": 8}, "eta_budget": None, "min_epochs": 2},
        "trainer": {"accelerator": "cpu", "enable_model_summary": False},
        "rollout": {"n_episodes": 2, "horizon": 15, "seed": 100, "n_workers": 0},
        "rollout_policy": {"source": "demo_oracle", "gate": "phi"},
        "arms": [{"name": "base", "kind": "base"},
                 {"name": "control", "guidance": "none", "finetune": {"trainable": "all", "optimizer": "base"}},
                 {"name": "control_frozen", "guidance": "none"}, {"name": "guides"},
                 {"name": "random_guidance", "ablation": "random_guidance"}],
    })
    report = run_experiment(cfg)
    rows = {r["arm"]: r for r in report["rows"]}
    assert all(r["episodes"] == 2 for r in rows.values())
    assert rows["control"]["epochs"] == rows["control_frozen"]["epochs"] == rows["guides"]["epochs"] == 2
    assert rows["guides"]["query_rate"] > 0 and math.isnan(rows["control"]["query_rate"])
    out = tmp_path / "runs" / "e2e"
    assert (out / "results.md").is_file() and (out / "results.png").is_file()
    assert (out / "guides" / "seed_0" / "final.ckpt").is_file()
    import torch

    base_sd = torch.load(tmp_path / "base.ckpt", weights_only=True)["state_dict"]
    for arm, phi_moved in (("control", True), ("control_frozen", False)):  # the seed's control trains φ too
        sd = torch.load(out / arm / "seed_0" / "final.ckpt", weights_only=True)["state_dict"]
        phi_keys = [k for k in base_sd if k.startswith("policy.net.nets.transformer.")]
        assert any(not torch.equal(sd[k], base_sd[k]) for k in phi_keys) == phi_moved, arm
    assert not (out / "random_guidance" / "seed_0" / "final.ckpt").exists()  # reuses the GUIDES weights
    # every GUIDES row says how much its instruction steered it (the arms without g say nothing)
    lev = rows["guides"]["leverage"]
    assert lev["windows"] > 0 and lev["shuffled_translation_rel"] >= 0 and set(lev["loss"]) == {"true", "shuffled", "zero"}
    assert rows["random_guidance"]["leverage"] == lev  # same weights, same figures
    assert rows["control"]["leverage"] is None and rows["base"]["leverage"] is None
    assert (out / "guides" / "seed_0" / "leverage.json").is_file()
    assert "Guidance leverage" in (out / "results.md").read_text()


def test_control_arm_alone_trains_the_epochs_of_its_guides_arm(tiny_guides_ckpt: tuple[Path, Path],
                                                               tmp_path: Path) -> None:
    """`--arms control` (e.g. run in its own process) still matches GUIDES' E_η: it used to get
    its own schedule (|η| = 0 -> min_epochs) because the GUIDES arm was not in the plan."""
    from guides_pl.experiments.runner import run_experiment

    guides_ckpt, labeled = tiny_guides_ckpt
    cfg = parse_experiment_config({
        "name": "alone", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"), "output_dir": str(tmp_path / "runs"),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                 "init_args": {"paths": str(labeled), "frame_stack": 4, "batch_size": 16, "train_filter_key": None,
                               "valid_filter_key": None}},
        "finetune": {"aem": {"d_aem": 8}, "eta_budget": None, "min_epochs": 1},
        "trainer": {"accelerator": "cpu", "enable_model_summary": False},
        "arms": [{"name": "control", "guidance": "none"}, {"name": "guides", "finetune": {"min_epochs": 2}}],
    })
    report = run_experiment(cfg, arms=["control"], skip_rollouts=True)
    assert [r["arm"] for r in report["rows"]] == ["control"]
    assert report["rows"][0]["epochs"] == 2 and report["rows"][0]["schedule_rule"] == "override"
    out = tmp_path / "runs" / "alone"
    train = json.loads((out / "control" / "seed_0" / "train.json").read_text())
    assert train["epochs_trained"] == 2
    assert (out / "guides" / "seed_0" / "final.ckpt").is_file()


def test_report_shows_errored_episodes(tmp_path: Path) -> None:
    cfg = parse_experiment_config({"name": "t", "base_ckpt": "b.ckpt", "data": DATA,
                                   "arms": [{"name": "guides"}]})
    summary = {"successes": 0, "episodes": 4, "success_rate": 0.0, "errors": 3}
    report = build_report(cfg, cfg.arms, {"guides": {0: {"rollouts": {"summary": summary}}}})
    assert report["rows"][0]["errors"] == 3
    assert "| guides | 4 (3 errored) | 0.0 |" in format_markdown(report)


def test_cached_rollouts_with_errored_episodes_are_rolled_out_again(tiny_guides_ckpt: tuple[Path, Path],
                                                                   tmp_path: Path) -> None:
    """An arm whose workers all timed out at startup (a loaded machine) was cached and reported
    as 0% success on every later run of the experiment."""
    from guides_pl.experiments.experiment import evaluate_arm

    guides_ckpt, labeled = tiny_guides_ckpt
    cfg = parse_experiment_config({
        "name": "again", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": str(labeled)}},
        "rollout": {"n_episodes": 1, "horizon": 3, "seed": 7, "n_workers": 0},
        "arms": [{"name": "base", "kind": "base"}],
    })
    out = tmp_path / "base" / "seed_0"
    out.mkdir(parents=True)
    crashed = {"summary": {"episodes": 1, "successes": 0, "errors": 1, "reasons": {"worker_crashed": 1}}}
    (out / "rollouts.json").write_text(json.dumps(crashed))
    result = evaluate_arm(cfg, cfg.arms[0], cfg.base_ckpt, out)
    assert result["summary"]["errors"] == 0 and result["summary"]["steps"] == 3
    assert json.loads((out / "rollouts.json").read_text())["summary"]["errors"] == 0
    assert evaluate_arm(cfg, cfg.arms[0], cfg.base_ckpt, out) == result  # a clean result is reused


def test_cached_rollouts_made_from_other_options_are_rolled_out_again(tiny_guides_ckpt: tuple[Path, Path],
                                                                      tmp_path: Path) -> None:
    """The cache was keyed by file existence: an arm whose options changed after it finished
    (here the horizon) kept its old episodes under the new config. A setting that does not
    decide outcomes (the number of workers) still reuses them; the old result is kept aside."""
    from guides_pl.experiments.experiment import evaluate_arm

    guides_ckpt, labeled = tiny_guides_ckpt
    spec = {
        "name": "keyed", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": str(labeled)}},
        "rollout": {"n_episodes": 1, "horizon": 3, "seed": 7, "n_workers": 0},
        "arms": [{"name": "base", "kind": "base"}],
    }
    out = tmp_path / "base"
    first = evaluate_arm(parse_experiment_config(spec), parse_experiment_config(spec).arms[0], spec["base_ckpt"], out)
    assert first["summary"]["steps"] == 3 and first["inputs_digest"]
    cfg = parse_experiment_config({**spec, "rollout": {**spec["rollout"], "episode_timeout_s": 600}})
    assert evaluate_arm(cfg, cfg.arms[0], spec["base_ckpt"], out) == first  # not an outcome setting
    cfg = parse_experiment_config({**spec, "rollout": {**spec["rollout"], "horizon": 4}})
    again = evaluate_arm(cfg, cfg.arms[0], spec["base_ckpt"], out)
    assert again["summary"]["steps"] == 4 and again["inputs_digest"] != first["inputs_digest"]
    stale = list(out.glob("rollouts.stale-*.json"))
    assert len(stale) == 1 and json.loads(stale[0].read_text()) == first
    assert json.loads((out / "rollouts.json").read_text())["summary"]["steps"] == 4


def test_a_finished_arm_is_retrained_when_its_finetune_options_change(tiny_guides_ckpt: tuple[Path, Path],
                                                                     tmp_path: Path) -> None:
    """`final.ckpt` existed, so an arm whose fine-tune arguments changed was not retrained."""
    from guides_pl.experiments.runner import run_experiment

    guides_ckpt, labeled = tiny_guides_ckpt
    spec = control_experiment("retrain", guides_ckpt.parent / "base.ckpt", labeled, tmp_path / "runs")
    run_experiment(parse_experiment_config(spec), skip_rollouts=True)
    arm = tmp_path / "runs" / "retrain" / "control" / "seed_0"
    first = json.loads((arm / "train.json").read_text())
    run_experiment(parse_experiment_config(spec), skip_rollouts=True)  # the same inputs: reused
    assert json.loads((arm / "train.json").read_text()) == first and not list(arm.glob("*.stale-*"))
    run_experiment(parse_experiment_config({**spec, "finetune": {"eta_budget": None, "min_epochs": 6}}),
                   skip_rollouts=True)
    again = json.loads((arm / "train.json").read_text())
    assert again["inputs_digest"] != first["inputs_digest"] and again["epochs_trained"] == 6 != first["epochs_trained"]
    assert sorted(p.suffix for p in arm.glob("*.stale-*")) == [".ckpt", ".json"]


def test_base_arm_is_rolled_out_once_whatever_the_number_of_seeds(tiny_guides_ckpt: tuple[Path, Path],
                                                                 tmp_path: Path) -> None:
    """With `seeds: [0, 1]` the base arm was rolled out per seed: the same checkpoint on the
    same episode seeds, so the pooled table counted every base episode twice (n doubled, the
    interval too narrow)."""
    from guides_pl.experiments.runner import run_experiment

    guides_ckpt, labeled = tiny_guides_ckpt
    cfg = parse_experiment_config({
        "name": "twoseeds", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"), "output_dir": str(tmp_path / "runs"),
        "seeds": [0, 1],
        "data": {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": str(labeled)}},
        "rollout": {"n_episodes": 2, "horizon": 3, "seed": 7, "n_workers": 0},
        "arms": [{"name": "base", "kind": "base"}],
    })
    row = run_experiment(cfg)["rows"][0]
    assert (row["episodes"], row["seeds"]) == (2, [0])
    out = tmp_path / "runs" / "twoseeds" / "base"
    assert (out / "rollouts.json").is_file() and not list(out.glob("seed_*"))


def test_training_seeds_change_the_batches_the_arms_see(tiny_guides_ckpt: tuple[Path, Path], tmp_path: Path) -> None:
    """The data module's shuffle seed was the same for every training seed, so two seeds of the
    control arm trained on the same batches and came out bit-identical (measured on Door:
    weight difference 0.0, the same outcome on all 50 episodes)."""
    import torch

    from guides_pl.experiments.experiment import data_spec_for_seed
    from guides_pl.experiments.runner import run_experiment

    guides_ckpt, labeled = tiny_guides_ckpt
    data = {"class_path": "guides_pl.data.RobomimicDataModule",
            "init_args": {"paths": str(labeled), "frame_stack": 4, "batch_size": 16, "train_filter_key": None,
                          "valid_filter_key": None}}
    assert data_spec_for_seed(data, 0)["init_args"]["seed"] == 0  # seed 0 keeps the configured order
    assert data_spec_for_seed({**data, "init_args": {**data["init_args"], "seed": 5}}, 2)["init_args"]["seed"] == 7
    cfg = parse_experiment_config({
        "name": "seeds", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"), "output_dir": str(tmp_path / "runs"),
        "seeds": [0, 1], "data": data,
        "finetune": {"aem": {"d_aem": 8}, "eta_budget": None, "min_epochs": 1},
        "trainer": {"accelerator": "cpu", "enable_model_summary": False},
        "arms": [{"name": "control", "guidance": "none"}, {"name": "guides"}],
    })
    run_experiment(cfg, arms=["control"], skip_rollouts=True)
    out = tmp_path / "runs" / "seeds" / "control"
    sd = [torch.load(out / f"seed_{s}" / "final.ckpt", map_location="cpu", weights_only=False)["state_dict"]
          for s in (0, 1)]
    diff = max((sd[0][k].float() - sd[1][k].float()).abs().max().item() for k in sd[0] if sd[0][k].is_floating_point())
    assert diff > 0


@pytest.mark.parametrize("task", ["lift", "can", "stack"])
def test_headline_configs_share_one_base(task: str) -> None:
    """The three headline configs name headline_base.yaml and set only what differs."""
    import yaml

    path = ROOT / "configs" / "experiments" / f"headline_{task}.yaml"
    own = yaml.safe_load(path.read_text())
    assert own["__base__"] == "headline_base.yaml" and "trainer" not in own and "output_dir" not in own
    cfg = load_experiment_config(path)
    assert cfg.trainer["accelerator"] == "cpu" and cfg.finetune["aem"] == {"d_aem": 8, "n_heads": 2}
    assert cfg.data["init_args"]["frame_stack"] == 10 and cfg.data_paths == [own["data"]["init_args"]["paths"]]
    assert cfg.rollout["horizon"] == own["rollout"]["horizon"] and cfg.rollout["n_episodes"] == 50


def test_an_episode_that_cannot_run_stops_the_arm_with_a_config_error(tiny_guides_ckpt: tuple[Path, Path],
                                                                      tmp_path: Path) -> None:
    """An arm whose policy cannot be built (here: its Instructor folder does not exist) recorded
    every episode as a failure and the experiment went on to a 0% row with exit 0; it now stops at
    the first episode with one line naming the config and the arm, and caches nothing."""
    from guides_pl.experiments.experiment import evaluate_arm

    guides_ckpt, labeled = tiny_guides_ckpt
    cfg = parse_experiment_config({
        "name": "broken", "base_ckpt": str(guides_ckpt.parent / "base.ckpt"),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": str(labeled)}},
        "rollout": {"n_episodes": 3, "horizon": 3, "seed": 7, "n_workers": 0},
        "rollout_policy": {"source": "instructor", "instructor": {"checkpoint": str(tmp_path / "no_instructor")}},
        "arms": [{"name": "guides"}],
    }, "broken.yaml")
    out = tmp_path / "guides" / "seed_0"
    with pytest.raises(ExperimentConfigError, match=r"^broken.yaml: arm guides: .*episode 0 .*stopped before the next"):
        evaluate_arm(cfg, cfg.arms[0], str(guides_ckpt), out)
    assert not (out / "rollouts.json").exists()


def test_an_arm_is_retrained_when_its_data_file_changes_in_place(tiny_guides_ckpt: tuple[Path, Path],
                                                                  tmp_path: Path) -> None:
    """Data files entered the cache key by path: relabelling a file in place (or retraining an
    Instructor in its folder) kept every arm trained on the old content."""
    import shutil

    import h5py

    from guides_pl.experiments.cache import content_digests
    from guides_pl.experiments.runner import run_experiment

    guides_ckpt, labeled = tiny_guides_ckpt
    data = shutil.copy(labeled, tmp_path / "data.hdf5")
    spec = control_experiment("content", guides_ckpt.parent / "base.ckpt", data, tmp_path / "runs")
    run_experiment(parse_experiment_config(spec), skip_rollouts=True)
    arm = tmp_path / "runs" / "content" / "control" / "seed_0"
    first = json.loads((arm / "train.json").read_text())
    before = content_digests(str(data))
    with h5py.File(data, "r+") as f:  # relabel one step in place: same path, other content
        f["data/demo_0/instructions/next_action"][0] = "Lift the cube vertically."
    assert content_digests(str(data)) != before
    run_experiment(parse_experiment_config(spec), skip_rollouts=True)
    again = json.loads((arm / "train.json").read_text())
    assert again["inputs_digest"] != first["inputs_digest"]
    assert sorted(p.suffix for p in arm.glob("*.stale-*")) == [".ckpt", ".json"]
    # an Instructor folder enters by its files' content
    folder = tmp_path / "instructor"
    folder.mkdir()
    (folder / "w.bin").write_bytes(b"a")
    one = content_digests(None, {"checkpoint": str(folder)})["instructor"]
    (folder / "w.bin").write_bytes(b"b")
    assert content_digests(None, {"checkpoint": str(folder)})["instructor"] != one
