"""Combining one experiment's results files (guides_pl/experiments/combine.py), on the headline's
committed results: arms run in separate sessions are analysed as one table only where a shared arm
(the bridge) shows the same policy on the same episodes."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from guides_pl.experiments.analyze_cli import main as analyze_main
from guides_pl.experiments.combine import combine_one, combine_reports
from guides_pl.experiments.inputs import load_results
from guides_pl.stats import wilson_interval

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


def _load(*names: str) -> list[dict]:
    return load_results([RESULTS / n for n in names])


def _write(tmp_path: Path, name: str, report: dict) -> Path:
    path = tmp_path / name
    path.write_text(json.dumps({k: v for k, v in report.items() if not k.startswith("_")}))
    return path


def test_files_bridged_by_a_shared_arm_become_one_table():
    # the stack's sweep (session 14) and its seed-0 references (session 13) share the fresh oracle
    sweep, refs = _load("headline_stack_clean_sweep_arms.json", "headline_stack_clean_refs_arms.json")
    combined = combine_one([sweep, refs])
    arms = [r["arm"] for r in combined["rows"]]
    assert arms[:4] == ["expert_oracle_fresh", "oracle_p10", "oracle_p25", "oracle_p50"]
    assert {"control", "guides", "random_guidance"} <= set(arms) and len(arms) == len(set(arms))
    assert combined["_paths"] == [sweep["_path"], refs["_path"]]


def test_a_shared_arm_with_fewer_seeds_keeps_the_fuller_row():
    primary, refs = _load("headline_can_clean_primary_arms.json", "headline_can_clean_refs_arms.json")
    combined = combine_one([refs, primary])  # refs first: its one-seed control is replaced
    control = next(r for r in combined["rows"] if r["arm"] == "control")
    assert control["seeds"] == [0, 1, 2] and control["episodes"] == 150
    assert "random_guidance" in [r["arm"] for r in combined["rows"]]


def test_no_shared_arm_is_refused():
    primary, frozen = _load("headline_stack_clean_primary_arms.json", "headline_stack_clean_frozen_arms.json")
    with pytest.raises(ValueError, match="no arm in common"):
        combine_reports([primary, frozen])


def test_a_bridge_that_disagrees_on_one_episode_is_refused():
    sweep, refs = _load("headline_stack_clean_sweep_arms.json", "headline_stack_clean_refs_arms.json")
    refs = copy.deepcopy(refs)
    row = next(r for r in refs["rows"] if r["arm"] == "expert_oracle_fresh")
    row["outcomes"]["0"]["7003"] = not row["outcomes"]["0"]["7003"]
    with pytest.raises(ValueError, match=r"'expert_oracle_fresh' differs .* on 1 episode\(s\) \(seed 0 episode 7003\)"):
        combine_reports([sweep, refs])


def test_other_test_episodes_or_base_are_refused():
    sweep, refs = _load("headline_stack_clean_sweep_arms.json", "headline_stack_clean_refs_arms.json")
    other = copy.deepcopy(refs)
    other["rollout"]["seed"] = 1000
    with pytest.raises(ValueError, match=r"'rollout.seed' is 1000"):
        combine_reports([sweep, other])
    other = copy.deepcopy(refs)
    other["base_ckpt"] = "runs/other/base.ckpt"
    with pytest.raises(ValueError, match="field 'base_ckpt'"):
        combine_reports([sweep, other])


def test_different_experiments_stay_separate_rows():
    reports = _load("headline_lift_clean_primary_arms.json", "headline_stack_clean_primary_arms.json",
                    "headline_can_clean_primary_arms.json")
    assert [r["name"] for r in combine_reports(reports)] == ["headline_lift", "headline_stack", "headline_can"]
    with pytest.raises(ValueError, match="name 3"):
        combine_one(reports)


def test_analyze_headline_pairs_arms_across_files(tmp_path, capsys):
    """The CLI pairs an arm of one file with an arm of the other; a refused combination is exit 2
    with one line naming the file, and writes nothing."""
    out = tmp_path / "combined"
    assert analyze_main(["headline", str(RESULTS / "headline_stack_clean_sweep_arms.json"),
                         str(RESULTS / "headline_stack_clean_refs_arms.json"), "--pair", "oracle_p10:guides",
                         "--out", str(out)]) == 0
    summary = json.loads(out.with_suffix(".json").read_text())
    (row,) = summary["rows"]
    (pair,) = row["paired"]["comparisons"]
    assert (pair["a"], pair["b"], pair["pairs"]) == ("oracle_p10", "guides", 50)
    capsys.readouterr()
    frozen = RESULTS / "headline_stack_clean_frozen_arms.json"
    bad = tmp_path / "bad"
    assert analyze_main(["headline", str(RESULTS / "headline_stack_clean_primary_arms.json"), str(frozen),
                         "--out", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(frozen) in err and "no arm in common" in err
    assert not list(tmp_path.glob("bad*"))


def test_analyze_sweep_draws_the_control_of_a_bridged_file(tmp_path):
    out = tmp_path / "sweep"
    assert analyze_main(["sweep", str(RESULTS / "headline_stack_clean_sweep_arms.json"),
                         str(RESULTS / "headline_stack_clean_refs_arms.json"), "--out", str(out)]) == 0
    sweep = json.loads(out.with_suffix(".json").read_text())
    assert sweep["reference"]["arm"] == "control" and sweep["reference"]["episodes"] == 50
    assert sorted(p["arm"] for p in sweep["points"]) == ["expert_oracle_fresh", "oracle_p10", "oracle_p25", "oracle_p50"]


def test_the_base_is_compared_by_its_bytes_where_both_files_record_them():
    sweep, refs = (copy.deepcopy(r) for r in _load("headline_stack_clean_sweep_arms.json",
                                                     "headline_stack_clean_refs_arms.json"))
    sweep["base_ckpt_sha256"] = refs["base_ckpt_sha256"] = "ab" * 32
    refs["base_ckpt"] = "elsewhere/epoch=99.ckpt"  # another folder, the same bytes
    assert len(combine_one([sweep, refs])["rows"]) == 9 + 3
    refs["base_ckpt"] = sweep["base_ckpt"]
    refs["base_ckpt_sha256"] = "cd" * 32  # the same path, other bytes
    with pytest.raises(ValueError, match="field 'base_ckpt_sha256'"):
        combine_reports([sweep, refs])


def _sweep_files() -> list[dict]:
    # seeds 0-2 of the references (session 14), the sweep's seed 0 (session 14, no base arm) and
    # seed 1 (session 15, with the base): the sweep's arms on disjoint training seeds
    return _load("headline_stack_clean_refs012_arms.json", "headline_stack_clean_sweep_arms.json",
                 "headline_stack_clean_sweep_s1_arms.json")


def test_an_arm_on_disjoint_training_seeds_is_pooled_from_its_outcomes():
    refs, seed0, seed1 = _sweep_files()
    combined = combine_one([refs, seed0, seed1])
    row = next(r for r in combined["rows"] if r["arm"] == "oracle_p10")
    a = next(r for r in seed0["rows"] if r["arm"] == "oracle_p10")
    b = next(r for r in seed1["rows"] if r["arm"] == "oracle_p10")
    assert row["seeds"] == [0, 1] and row["episodes"] == 100 == a["episodes"] + b["episodes"]
    assert row["successes"] == a["successes"] + b["successes"]
    assert row["success_per_seed"] == a["success_per_seed"] + b["success_per_seed"]
    assert row["success_ci95"] == pytest.approx(list(wilson_interval(row["successes"], 100)))
    assert row["cost"]["rollout_s"] == pytest.approx(a["cost"]["rollout_s"] + b["cost"]["rollout_s"])
    # pooled over each run's own recorded steps: not recomputable from two figures, so listed per part
    assert row["instruction_agreement"] is None
    assert [(p["seeds"], p["instruction_agreement"]) for p in row["parts"]] == [
        ([0], a["instruction_agreement"]), ([1], b["instruction_agreement"])]
    # the fresh oracle: seeds 0 and 1 nested in the references' 0-2, the fuller row kept
    fresh = next(r for r in combined["rows"] if r["arm"] == "expert_oracle_fresh")
    assert fresh["seeds"] == [0, 1, 2] and "parts" not in fresh
    assert [r["arm"] for r in seed0["rows"]] == ["expert_oracle_fresh", "oracle_p10", "oracle_p25", "oracle_p50"]
    assert [r["successes"] for r in seed1["rows"] if r["arm"] == "oracle_p10"] == [b["successes"]]  # inputs unaltered


def test_the_base_bridges_whatever_training_seed_its_run_filed_it_under():
    refs, _, seed1 = _sweep_files()
    (base_refs,) = [r for r in refs["rows"] if r["arm"] == "base"]
    (base_new,) = [r for r in seed1["rows"] if r["arm"] == "base"]
    assert list(base_refs["outcomes"]) == ["0"] and list(base_new["outcomes"]) == ["1"]
    only_base = {**seed1, "rows": [base_new] + [r for r in seed1["rows"] if r["arm"].startswith("oracle_p")]}
    combined = combine_one([refs, only_base])
    assert next(r for r in combined["rows"] if r["arm"] == "base") is base_refs
    flipped = copy.deepcopy(only_base)
    flipped["rows"][0]["outcomes"]["1"]["7004"] = 1 - flipped["rows"][0]["outcomes"]["1"]["7004"]
    with pytest.raises(ValueError, match=r"'base' differs .* on 1 episode\(s\) \(episode 7004\)"):
        combine_reports([refs, flipped])


def test_shared_arms_only_on_other_seeds_are_no_bridge_and_other_arms_are_not_pooled():
    _, seed0, seed1 = _sweep_files()
    with pytest.raises(ValueError, match="no arm has episodes in common"):
        combine_reports([seed0, seed1])  # seed 0 has no base: every shared arm ran on another seed
    refs, seed0, seed1 = (copy.deepcopy(r) for r in _sweep_files())
    next(r for r in seed1["rows"] if r["arm"] == "oracle_p10")["rollout"]["corrupt_p"] = 0.2
    with pytest.raises(ValueError, match=r"'oracle_p10' has rollout .* not the same arm"):
        combine_reports([refs, seed0, seed1])


def test_equal_figures_of_two_parts_pool_to_that_figure():
    # Lift's references: seeds 0-1 (session 11) and seed 2 (session 15), bridged by the base
    combined = combine_one(_load("headline_lift_clean_primary_arms.json", "headline_lift_clean_refs_seeds01_arms.json",
                                 "headline_lift_clean_refs_s2_arms.json"))
    rows = {r["arm"]: r for r in combined["rows"]}
    assert rows["expert_oracle_fresh"]["seeds"] == [0, 1, 2] and rows["expert_oracle_fresh"]["instruction_agreement"] == 1.0
    gated = rows["expert_oracle"]
    assert gated["instruction_agreement"] is None and len({p["instruction_agreement"] for p in gated["parts"]}) == 2
    assert rows["guides"]["seeds"] == [0, 1, 2] and "parts" not in rows["guides"]  # nested in the primary file's
