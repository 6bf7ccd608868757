"""Paired statistics: McNemar's exact test, the paired bootstrap, the minimum detectable
difference, and the paired section of `guides-pl analyze headline`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from scipy.stats import binomtest

from guides_pl.cli import main
from guides_pl.experiments.headline import summarize
from guides_pl.experiments.inputs import load_results
from guides_pl.experiments.paired import arm_outcomes, compare
from guides_pl.stats import mcnemar_exact, mcnemar_mdd, mcnemar_power, paired_bootstrap, wilson_interval


def test_mcnemar_exact_hand_computed_cases() -> None:
    # b = 0, c = 5: 2 * (1/2)^5; b = 1, c = 9: 2 * (1 + 10) / 2^10; b = c: 1
    assert mcnemar_exact(0, 5) == pytest.approx(0.0625)
    assert mcnemar_exact(1, 9) == pytest.approx(22 / 1024)
    assert mcnemar_exact(9, 1) == mcnemar_exact(1, 9)
    assert mcnemar_exact(4, 4) == 1.0 and mcnemar_exact(0, 0) == 1.0
    for b, c in [(7, 2), (12, 30), (0, 1), (25, 40)]:
        assert mcnemar_exact(b, c) == pytest.approx(binomtest(b, b + c, 0.5).pvalue, rel=1e-12)
    with pytest.raises(ValueError):
        mcnemar_exact(-1, 3)


def test_paired_bootstrap_resamples_episode_seeds() -> None:
    # every pair the same difference: no spread
    assert paired_bootstrap([[1.0], [1.0, 1.0], [1.0]]) == (1.0, 1.0, 1.0)
    assert all(math.isnan(x) for x in paired_bootstrap([]))
    # 100 independent clusters, 30 at +1, 10 at -1, 60 at 0: close to the normal interval
    clusters = [[1.0]] * 30 + [[-1.0]] * 10 + [[0.0]] * 60
    est, lo, hi = paired_bootstrap(clusters, n_boot=4000)
    sd = math.sqrt((0.4 - 0.2**2) / 100)
    assert est == pytest.approx(0.2)
    assert lo == pytest.approx(0.2 - 1.96 * sd, abs=0.02) and hi == pytest.approx(0.2 + 1.96 * sd, abs=0.02)
    assert paired_bootstrap(clusters, n_boot=500, seed=3) == paired_bootstrap(clusters, n_boot=500, seed=3)
    # pairs that share an episode seed move together: clustering widens the interval
    dup = [[1.0, 1.0, 1.0]] * 30 + [[-1.0, -1.0, -1.0]] * 10 + [[0.0, 0.0, 0.0]] * 60
    flat = [[x] for c in dup for x in c]
    _, lo_c, hi_c = paired_bootstrap(dup, n_boot=2000)
    _, lo_f, hi_f = paired_bootstrap(flat, n_boot=2000)
    assert hi_c - lo_c > 1.5 * (hi_f - lo_f)


def test_minimum_detectable_difference() -> None:
    n, psi = 150, 0.3
    connor = mcnemar_mdd(n, psi, method="connor")
    # Connor's sample-size formula gives back n at its MDD
    za, zb = 1.959963984540054, 0.8416212335729143
    assert (za * math.sqrt(psi) + zb * math.sqrt(psi - connor**2)) ** 2 / connor**2 == pytest.approx(n, rel=1e-6)
    exact = mcnemar_mdd(n, psi)
    assert exact > connor  # the exact test is conservative
    assert mcnemar_power(n, (psi + exact) / 2, (psi - exact) / 2) == pytest.approx(0.8, abs=1e-4)
    assert mcnemar_power(n, (psi + 0.9 * exact) / 2, (psi - 0.9 * exact) / 2) < 0.8
    # more pairs detect less; no discordance or too few pairs: nothing detectable
    assert mcnemar_mdd(600, psi) < exact / 1.8
    assert math.isnan(mcnemar_mdd(150, 0.0)) and math.isnan(mcnemar_mdd(10, 0.3))
    # exact power by hand for n = 5, all pairs discordant one way (p10 = 1): b = 5 always,
    # p = 0.0625 > 0.05, never rejected; at n = 6 p = 0.03125, always rejected
    assert mcnemar_power(5, 1.0, 0.0) == 0.0 and mcnemar_power(6, 1.0, 0.0) == pytest.approx(1.0)


def test_compare_pairs_by_training_and_episode_seed() -> None:
    a = {(0, 1000): True, (0, 1001): True, (0, 1002): False, (1, 1000): True, (1, 1001): False, (1, 1002): True}
    b = {(0, 1000): False, (0, 1001): True, (0, 1002): False, (1, 1000): False, (1, 1001): False, (1, 1002): False}
    c = compare(a, b, n_boot=200)
    assert (c["pairs"], c["episode_seeds"], c["training_seeds"]) == (6, 3, [0, 1])
    assert (c["a_only"], c["b_only"]) == (3, 0) and c["mcnemar_p"] == pytest.approx(0.25)
    assert c["difference"] == pytest.approx(0.5) and c["discordance"] == pytest.approx(0.5)
    # the base arm, rolled out once, pairs under its own seed only
    base = {(0, 1000): False, (0, 1001): False, (0, 1002): True}
    assert compare(a, base, n_boot=50)["pairs"] == 3


def _rows(outcomes: dict[str, dict[int, list[int]]]) -> list[dict]:
    rows = []
    for arm, per_seed in outcomes.items():
        succ = sum(sum(v) for v in per_seed.values())
        n = sum(len(v) for v in per_seed.values())
        rows.append({"arm": arm, "successes": succ, "episodes": n, "success_rate": succ / n,
                     "success_ci95": list(wilson_interval(succ, n)), "seeds": sorted(per_seed),
                     "outcomes": {str(s): {str(1000 + i): x for i, x in enumerate(v)} for s, v in per_seed.items()}})
    return rows


def test_headline_prints_paired_comparisons(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # 20 episodes x 2 seeds; GUIDES wins 8 pairs control loses, loses 1
    control = {0: [1] * 10 + [0] * 10, 1: [1] * 10 + [0] * 10}
    guides = {0: [1] * 10 + [1] * 5 + [0] * 5, 1: [0] + [1] * 9 + [1] * 3 + [0] * 7}
    rep = {"name": "lift", "seeds": [0, 1], "rows": _rows({"base": {0: [0] * 20}, "control": control, "guides": guides})}
    path = tmp_path / "lift" / "results.json"
    path.parent.mkdir()
    path.write_text(json.dumps(rep))
    s = summarize(load_results([path]))
    comps = {(c["a"], c["b"]): c for c in s["rows"][0]["paired"]["comparisons"]}
    gc = comps[("guides", "control")]
    assert (gc["a_only"], gc["b_only"], gc["pairs"]) == (8, 1, 40)
    assert gc["mcnemar_p"] == pytest.approx(binomtest(8, 9, 0.5).pvalue)
    assert comps[("base", "control")]["pairs"] == 20
    assert main(["analyze", "headline", str(path), "--out", str(tmp_path / "h"), "--pair", "guides:control"]) == 0
    out = capsys.readouterr().out
    assert "| lift | guides − control | 40 (2×20) | 68% vs 50% | +18 pts" in out
    assert f"| 8 / 1 | {binomtest(8, 9, 0.5).pvalue:.3f} |" in out
    assert "base − control" not in out  # --pair restricts the comparisons


def test_outcomes_from_rollouts_beside_an_old_results_json(tmp_path: Path) -> None:
    """A results.json written before rows carried `outcomes` is read from its rollouts.json files."""
    root = tmp_path / "exp"
    for arm, seed_dir, succ in (("base", None, [0, 1]), ("control", "seed_0", [1, 1]), ("control", "seed_1", [0, 1])):
        d = root / arm / (seed_dir or "")
        d.mkdir(parents=True, exist_ok=True)
        (d / "rollouts.json").write_text(json.dumps(
            {"episodes": [{"index": i, "seed": 1000 + i, "success": bool(x)} for i, x in enumerate(succ)]}))
    rows = [{"arm": a, "episodes": n, "successes": k, "success_rate": k / n, "success_ci95": [0.0, 1.0], "seeds": s}
            for a, n, k, s in (("base", 2, 1, [0]), ("control", 4, 3, [0, 1]), ("guides", 2, 1, [0]))]
    rep = {"name": "old", "seeds": [0, 1], "rows": rows, "_path": str(root / "results.json")}
    assert arm_outcomes(rep, "base") == {(0, 1000): False, (0, 1001): True}
    assert arm_outcomes(rep, "control") == {(0, 1000): True, (0, 1001): True, (1, 1000): False, (1, 1001): True}
    assert arm_outcomes(rep, "guides") is None
    from guides_pl.experiments.headline import format_markdown

    md = format_markdown(summarize([rep]))
    assert "base − control | 2 (1×2)" in md
    assert "old: no per-episode outcomes for guides" in md


def test_holm_adjustment_and_the_across_seed_test() -> None:
    from guides_pl.stats import across_seeds_test, holm_adjust

    # Holm by hand: sorted 0.01, 0.02, 0.04 -> 3*0.01, max(0.03, 2*0.02), max(0.04, 1*0.04)
    assert holm_adjust([0.04, 0.01, 0.02]) == pytest.approx([0.04, 0.03, 0.04])
    assert holm_adjust([0.5, 0.6]) == pytest.approx([1.0, 1.0])
    adj = holm_adjust([0.01, math.nan])
    assert adj[0] == pytest.approx(0.01) and math.isnan(adj[1])
    t = across_seeds_test([0.10, 0.20, 0.15])
    from scipy.stats import ttest_1samp

    assert t["p"] == pytest.approx(ttest_1samp([0.10, 0.20, 0.15], 0.0).pvalue) and t["seeds"] == 3
    assert math.isnan(across_seeds_test([0.2])["p"]) and math.isnan(across_seeds_test([0.1, 0.1])["p"])


def test_headline_primary_family_is_holm_adjusted_with_per_seed_differences(tmp_path: Path) -> None:
    from guides_pl.experiments.headline import format_markdown

    def seed_rows(wins: list[int]) -> dict[int, list[bool]]:  # per seed: GUIDES succeeds on the first w episodes
        return {s: [i < w for i in range(20)] for s, w in enumerate(wins)}

    reports = []
    for name, control, guides in (("a", [5, 5, 5], [12, 14, 13]), ("b", [8, 8, 8], [9, 8, 10])):
        rep = {"name": name, "seeds": [0, 1, 2], "rows": _rows({"control": seed_rows(control),
                                                              "guides": seed_rows(guides)})}
        path = tmp_path / name / "results.json"
        path.parent.mkdir()
        path.write_text(json.dumps(rep))
        reports.append(path)
    s = summarize(load_results(reports))
    prim = {r["experiment"]: r["primary"] for r in s["rows"]}
    assert s["primary_family"] == ["a", "b"]
    ps = [prim["a"]["mcnemar_p"], prim["b"]["mcnemar_p"]]
    assert [prim["a"]["holm_p"], prim["b"]["holm_p"]] == pytest.approx(
        [min(1.0, 2 * min(ps)), max(min(1.0, 2 * min(ps)), max(ps))] if ps[0] < ps[1] else [max(ps), 2 * min(ps)])
    assert prim["a"]["per_seed"] == pytest.approx({"0": 7 / 20, "1": 9 / 20, "2": 8 / 20})
    assert prim["a"]["across_seeds"]["seeds"] == 3 and prim["a"]["across_seeds"]["p"] < 0.01
    md = format_markdown(s)
    assert "Primary tests (GUIDES − control" in md and "| a | +40 [" in md and "0: +35, 1: +45, 2: +40" in md
