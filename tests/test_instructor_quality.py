"""The Instructor recipe configs and the held-out quality benchmark (benchmarks/instructor_quality.py)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_instructor_labelers import _scripted_lift, _write_hdf5  # noqa: E402

from guides_pl.instructor.dataset import InstructorDataModule  # noqa: E402
from guides_pl.instructor.module import InstructorModule  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY_CONFIGS = sorted((ROOT / "configs" / "instructor").glob("tiny_*.yaml"))


def _benchmark():
    spec = importlib.util.spec_from_file_location("instructor_quality", ROOT / "benchmarks" / "instructor_quality.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("cfg", TINY_CONFIGS, ids=lambda p: p.name)
def test_tiny_recipe_configs_build_the_module_and_data(cfg: Path) -> None:
    """Every key of the shipped recipes is a real argument (the benchmark trains with them)."""
    model_args, data_args, trainer_args = _benchmark().load_recipe(cfg)
    m = InstructorModule(**model_args)
    assert m.hparams.finetune == "full" and m.trainable_fraction == 1.0
    dm = InstructorDataModule(**data_args)
    assert dm.hparams.batch_size > 0 and int(trainer_args["max_epochs"]) > 0


def test_load_recipe_names_the_file_on_bad_config(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: [unclosed\n")
    with pytest.raises(SystemExit, match="bad.yaml"):
        _benchmark().load_recipe(bad)


@pytest.mark.slow
def test_benchmark_reports_accuracy_confusion_and_confidence(tmp_path: Path) -> None:
    obs, _ = _scripted_lift(n_approach=6, n_descend=5, n_grasp=4, n_lift=6)
    rng = np.random.default_rng(0)
    obs["agentview_image"] = rng.integers(0, 255, (len(obs["robot0_eef_pos"]), 16, 16, 3), dtype=np.uint8)
    data = _write_hdf5(tmp_path / "lift.hdf5", [obs, obs, obs])
    out = tmp_path / "q.json"
    rc = _benchmark().main(["--data", str(data), "--test-demos", "1", "--epochs", "1", "--image-size", "16",
                            "--stride", "4", "--save-dir", str(tmp_path / "saved"), "--out", str(out)])
    assert rc == 0
    s = json.loads(out.read_text())
    n = s["test_steps"]
    assert s["train_demos"] == 2 and s["test_demos"] == 1 and n == len(obs["robot0_eef_pos"])
    assert 0.0 <= s["verb_accuracy"] <= 1.0
    assert sum(sum(row.values()) for row in s["confusion"].values()) == n
    assert s["confidence_right"]["n"] + s["confidence_wrong"]["n"] == n
    assert s["recipe"]["finetune"] == "full" and s["epochs"] == 1
    assert (tmp_path / "saved" / "guides_pl_instructor.json").exists()
