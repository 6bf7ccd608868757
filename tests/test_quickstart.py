"""The README's main job, end to end at the smallest scale: collect → label → base → Instructor →
experiment (base / control / GUIDES on the same seeds) → table + PNG."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.slow
def test_quickstart_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from guides_pl.quickstart import main

    out = tmp_path / "qs"
    argv = ["--out", str(out), "--demos", "3", "--base-epochs", "1", "--instructor-epochs", "1",
            "--episodes", "2", "--horizon", "30", "--workers", "1"]
    assert main(argv) == 0
    res = out / "experiments" / "quickstart"
    assert (res / "results.png").stat().st_size > 0
    report = json.loads((res / "results.json").read_text())
    text = json.dumps(report)
    for arm in ("base", "control", "guides"):
        assert f'"{arm}"' in text
    assert (out / "base" / "checkpoints" / "last.ckpt").is_file()
    # a second run reuses every finished step instead of redoing it
    done = [out / "lift.hdf5", out / "base" / "checkpoints" / "last.ckpt", out / "instructor" / "guides_pl_instructor.json"]
    stamps = {p: p.stat().st_mtime_ns for p in done}
    capsys.readouterr()
    assert main(argv) == 0
    block = capsys.readouterr().out.split("quickstart steps (wall clock):")[1].split("  total")[0]
    steps = [line.split()[0] for line in block.strip().splitlines()]
    assert steps == ["experiment"], steps  # collect, label, fit (base, Instructor) skipped
    assert {p: p.stat().st_mtime_ns for p in done} == stamps
    again = json.loads((res / "results.json").read_text())
    assert [r["outcomes"] for r in again["rows"]] == [r["outcomes"] for r in report["rows"]]


def test_the_quickstart_guides_arm_is_the_shipped_recipe(tmp_path: Path) -> None:
    """The README's job fine-tunes GUIDES as the Lift headline does (the shipped recipe, which
    tests/test_guidance_recipe.py keeps equal to headline_lift.yaml's guides arm)."""
    import yaml

    from guides_pl.quickstart import CONFIGS, RECIPE_KEYS, _experiment_config, build_parser

    args = build_parser().parse_args(["--out", str(tmp_path)])
    cfg = yaml.safe_load(_experiment_config(args, tmp_path, tmp_path / "d.hdf5", tmp_path / "b.ckpt",
                                            tmp_path / "i").read_text())
    recipe = yaml.safe_load((CONFIGS / "guidance" / "guides_bc_transformer_cpu.yaml").read_text())["model"]["init_args"]
    guides = next(a for a in cfg["arms"] if a["name"] == "guides")
    assert {k: guides["finetune"][k] for k in RECIPE_KEYS} == {k: recipe[k] for k in RECIPE_KEYS}
    assert set(RECIPE_KEYS) <= set(guides["finetune"]) and [a["name"] for a in cfg["arms"]] == ["base", "control", "guides"]
