"""Guidance in the loop: a GUIDES checkpoint through `guides-pl evaluate` records the query rate
and the time spent in the instruction source."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def guided_ckpt(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(GUIDES checkpoint fine-tuned for 4 steps from a 3-step base, the labeled demos)."""
    import lightning.pytorch as pl
    import torch

    from guides_pl.data import RobomimicDataModule
    from guides_pl.guidance.finetune import GuidanceFinetune
    from guides_pl.instructor.label_cli import main as label_main
    from guides_pl.policies.modeling_bc_transformer import BCTransformerModule

    root = tmp_path_factory.mktemp("guided")
    labeled = root / "lift_labeled.hdf5"
    shutil.copy(lift_hdf5, labeled)
    assert label_main(["--data", str(labeled)]) == 0

    def fit(module, **kw) -> pl.Trainer:
        t = pl.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                       enable_model_summary=False, default_root_dir=str(root), **kw)
        t.fit(module, RobomimicDataModule(str(labeled), frame_stack=4, batch_size=16, train_filter_key=None,
                                          valid_filter_key=None))
        return t

    torch.manual_seed(0)
    base = BCTransformerModule(config={"embed_dim": 32, "num_layers": 1, "num_heads": 2, "context_length": 4},
                               epoch_every_n_steps=3)
    fit(base, max_epochs=1).save_checkpoint(str(root / "base.ckpt"))
    guides = GuidanceFinetune(str(root / "base.ckpt"), guidance="aem", aem={"d_aem": 8}, schedule_override=1,
                              eta_budget=None)
    fit(guides, max_steps=4).save_checkpoint(str(root / "guides.ckpt"))
    return root / "guides.ckpt", labeled


@pytest.mark.slow
def test_guided_evaluate_records_query_rate_and_instructor_time(guided_ckpt, tmp_path: Path, capsys) -> None:
    from guides_pl.evaluation.evaluate_cli import main

    ckpt, labeled = guided_ckpt
    out = tmp_path / "eval"
    argv = ["--ckpt", str(ckpt), "--guidance", "oracle", "--labels", str(labeled), "--gate", "phi",
            "--tau-sim", "0.95", "--episodes", "2", "--workers", "1", "--horizon", "15", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert "Lift" in capsys.readouterr().out
    run = json.loads((out / "result.json").read_text())["runs"][0]
    assert run["policy"]["entry"] == "guided" and run["policy"]["options"]["source"] == "oracle"
    for e in run["episodes"]:
        assert e["length"] == 15 and e["reason"] == "horizon", e["reason"]
        g = e["guidance"]
        assert 1 <= g["instructor_queries"] <= 15 and g["query_rate"] == pytest.approx(g["instructor_queries"] / 15)
        assert e["time_instructor_s"] == g["instructor_time_s"] > 0
    s = run["summary"]
    assert 0 < s["guidance"]["query_rate"] <= 1 and s["time_per_step_ms"]["instructor"] > 0

    # Guidance options on a base checkpoint are a usage error, not a silent base rollout.
    base = ckpt.with_name("base.ckpt")
    assert main(["--ckpt", str(base), "--guidance", "oracle", "--episodes", "1", "--out", str(tmp_path / "x")]) == 2
    assert "need a GUIDES checkpoint" in capsys.readouterr().err
