"""The instruction-accuracy sweep: a source made wrong with probability p, reproducibly per
episode seed, in rollouts and experiment configs; and its figure."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guides_pl.experiments.diagnostics.corrupt import (
    CorruptedSource,
    corrupt_source,
    sweep_arms,
    task_vocabularies,
)
from guides_pl.experiments.diagnostics.entries import experiment_entry
from guides_pl.guidance.instructions import FixedSource
from guides_pl.stats import wilson_interval

#: the guided policy as an experiment builds it (its diagnostics: agreement recording, corruption)
GUIDED = experiment_entry("guided")


VOCAB = ["Approach the cube.", "Grasp the cube.", "Lift the cube."]


def _calls(src: CorruptedSource, n: int, task: str = "lift it", episode_seed: int = 1000) -> list[str]:
    src.reset()
    src.start_episode(0, episode_seed)
    return [src({}, task) for _ in range(n)]


def test_corruption_rate_and_wrong_labels() -> None:
    true = VOCAB[0]
    assert set(_calls(CorruptedSource(FixedSource(true), 0.0, VOCAB), 200)) == {true}
    always = _calls(CorruptedSource(FixedSource(true), 1.0, VOCAB), 200)
    assert set(always) == set(VOCAB[1:])  # always a *different* label, both drawn
    src = CorruptedSource(FixedSource(true), 0.25, VOCAB)
    out = _calls(src, 4000)
    rate = sum(x != true for x in out) / len(out)
    lo, hi = wilson_interval(round(0.25 * 4000), 4000)
    assert lo - 0.01 < rate < hi + 0.01
    stats = src.episode_stats()
    assert stats["corrupt_rate"] == pytest.approx(rate) and stats["corrupt_queries"] == sum(x != true for x in out)
    with pytest.raises(ValueError, match="corrupt_p must lie in"):
        CorruptedSource(FixedSource(true), 1.5, VOCAB)
    with pytest.raises(ValueError, match=">= 2 labels"):
        CorruptedSource(FixedSource(true), 0.1, [true])


def test_corruption_is_seeded_by_the_episode_seed() -> None:
    src = CorruptedSource(FixedSource(VOCAB[0]), 0.5, VOCAB, seed=3)
    a = _calls(src, 50, episode_seed=1000)
    _calls(src, 50, episode_seed=1001)
    assert _calls(src, 50, episode_seed=1000) == a  # whatever ran before (another worker's episodes)
    assert _calls(src, 50, episode_seed=1001) != a
    assert _calls(CorruptedSource(FixedSource(VOCAB[0]), 0.5, VOCAB, seed=3), 50, episode_seed=1000) == a
    assert _calls(CorruptedSource(FixedSource(VOCAB[0]), 0.5, VOCAB, seed=4), 50, episode_seed=1000) != a
    # the same uniform stream at every p: a corruption at p = 0.1 is also one at p = 0.25
    low = _calls(CorruptedSource(FixedSource(VOCAB[0]), 0.1, VOCAB), 300)
    high = _calls(CorruptedSource(FixedSource(VOCAB[0]), 0.25, VOCAB), 300)
    assert all(h != VOCAB[0] for lo_, h in zip(low, high, strict=True) if lo_ != VOCAB[0])


def test_wrong_labels_come_from_the_task_vocabulary() -> None:
    vocab = {"lift it": VOCAB, "open the door": ["Pull the door handle.", "Approach the door handle."]}
    src = CorruptedSource(FixedSource("Approach the door handle."), 1.0, vocab)
    assert set(_calls(src, 100, task="open the door")) == {"Pull the door handle."}
    assert set(_calls(src, 100, task="unknown task")) <= set(VOCAB) | {"Pull the door handle."}


def test_vocabulary_read_from_labeled_demos(tiny_guides_ckpt: tuple[Path, Path]) -> None:
    _, labeled = tiny_guides_ckpt
    vocab = task_vocabularies([labeled])
    [(task, labels)] = vocab.items()
    assert "lift" in task.lower() and len(labels) >= 3 and all(x.endswith(".") for x in labels)
    assert corrupt_source(FixedSource(labels[0]), 0.0, [str(labeled)]) is not None
    assert isinstance(corrupt_source(FixedSource(labels[0]), 0.25, str(labeled)), CorruptedSource)
    with pytest.raises(ValueError, match="needs options\\['dataset'\\]"):
        corrupt_source(FixedSource(labels[0]), 0.25, None)


@pytest.mark.slow
def test_guided_rollouts_with_corrupted_oracle(tiny_guides_ckpt: tuple[Path, Path]) -> None:
    """`corrupt_p` through the guided entry: each episode reports its corruption rate, and two
    runs of the same episode seeds corrupt the same queries."""
    from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
    from guides_pl.evaluation.specs import PolicySpec, env_args_from_checkpoint

    ckpt, labeled = tiny_guides_ckpt
    spec = PolicySpec(entry=GUIDED, checkpoint=str(ckpt),
                      options={"source": "demo_oracle", "dataset": [str(labeled)], "tau_sim": 1.0, "gate": "phi",
                               "corrupt_p": 0.5})
    env_args = env_args_from_checkpoint(ckpt)
    run = run_rollouts(spec, env_args, RolloutConfig(n_episodes=2, horizon=12, seed=100, n_workers=0)).to_dict()
    # episode 1 alone (as a worker that ran no episode before would): the same corruptions
    alone = run_rollouts(spec, env_args, RolloutConfig(n_episodes=2, horizon=12, seed=100, n_workers=0,
                                                       episode_indices=[1])).to_dict()
    eps = run["episodes"]
    assert all(e["reason"] == "horizon" for e in eps), [e["reason"] for e in eps]
    queries = sum(e["guidance"]["instructor_queries"] for e in eps)
    corrupted = sum(e["guidance"]["corrupt_queries"] for e in eps)
    assert queries == 24 and 0 < corrupted < queries
    [again] = alone["episodes"]
    assert again["seed"] == eps[1]["seed"] == 101
    assert again["guidance"]["corrupt_queries"] == eps[1]["guidance"]["corrupt_queries"]
    assert 0 < run["summary"]["guidance"]["corrupt_rate"] < 1


def test_sweep_arms_parse_as_experiment_arms() -> None:
    from guides_pl.experiments.experiment import parse_experiment_config

    arms = sweep_arms()
    assert [a["name"] for a in arms] == ["expert_oracle_p10", "expert_oracle_p25", "expert_oracle_p50"]
    cfg = parse_experiment_config({"base_ckpt": "b.ckpt", "data": {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": "d.hdf5"}},
                                   "arms": [{"name": "guides"}, *arms]}, "sweep.yaml")
    assert cfg.arm("expert_oracle_p25").rollout == {"source": "expert_oracle", "corrupt_p": 0.25, "tau_sim": 1.0}
    assert cfg.arm("expert_oracle_p25").train_from == "guides"


def _row(arm: str, succ: int, n: int, rollout: dict, corrupt_rate: float | None = None) -> dict:
    return {"arm": arm, "successes": succ, "episodes": n, "success_rate": succ / n,
            "success_ci95": list(wilson_interval(succ, n)), "rollout": rollout,
            "guidance_stats": {} if corrupt_rate is None else {"corrupt_rate": corrupt_rate}}


def test_sweep_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from guides_pl.cli import main

    rep = {"name": "lift_sweep", "rows": [
        _row("control", 20, 50, {}), _row("guides", 25, 50, {}),
        _row("expert_oracle", 40, 50, {"source": "expert_oracle", "tau_sim": 1.0}),
        _row("expert_oracle_p50", 22, 50, {"source": "expert_oracle", "corrupt_p": 0.5}, corrupt_rate=0.48),
        _row("expert_oracle_p10", 36, 50, {"source": "expert_oracle", "corrupt_p": 0.1}),
        # another oracle (its own options) is not a point of the sweep: it plotted at 100% accuracy
        _row("hindsight_label", 45, 50, {"source": "expert_oracle", "oracle": {"hindsight": True}})]}
    path = tmp_path / "results.json"
    path.write_text(json.dumps(rep))
    assert main(["analyze", "sweep", str(path), "--out", str(tmp_path / "fig" / "sweep")]) == 0
    out = capsys.readouterr().out
    assert "| expert_oracle_p50 | 0.5 | 52.0% | 22/50 (44%)" in out  # measured accuracy
    assert "| expert_oracle_p10 | 0.1 | 90.0% (nominal) | 36/50" in out
    data = json.loads((tmp_path / "fig" / "sweep.json").read_text())
    assert [p["arm"] for p in data["points"]] == ["expert_oracle_p50", "expert_oracle_p10", "expert_oracle"]
    assert data["reference"]["arm"] == "control"
    assert (tmp_path / "fig" / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    path.write_text(json.dumps({"name": "x", "rows": [_row("control", 1, 2, {})]}))
    assert main(["analyze", "sweep", str(path)]) == 2
    assert "no arm with rollout source 'expert_oracle'" in capsys.readouterr().err


def test_the_sweep_on_the_fresh_oracle_takes_its_p0_arm_not_the_gated_one(tmp_path: Path) -> None:
    """Issue 30's headline: the sweep arms and their p = 0 arm ask the oracle at every step
    (`oracle: {every_step: true}`) and a gated `expert_oracle` arm sits beside them. The sweep
    used to drop every arm with its own oracle options, so it plotted the gated arm alone."""
    from guides_pl.experiments.sweep_figure import build_sweep

    fresh = {"every_step": True}
    rep = {"name": "headline_lift", "rows": [
        _row("control", 32, 50, {}),
        _row("expert_oracle", 34, 50, {"source": "expert_oracle"}),
        _row("expert_oracle_fresh", 34, 50, {"source": "expert_oracle", "oracle": fresh}),
        _row("oracle_p10", 34, 50, {"source": "expert_oracle", "oracle": fresh, "corrupt_p": 0.1}),
        _row("oracle_p25", 34, 50, {"source": "expert_oracle", "oracle": fresh, "corrupt_p": 0.25}),
        _row("oracle_p50", 32, 50, {"source": "expert_oracle", "oracle": fresh, "corrupt_p": 0.5})]}
    points = build_sweep(rep)["points"]
    assert [p["arm"] for p in points] == ["oracle_p50", "oracle_p25", "oracle_p10", "expert_oracle_fresh"]
