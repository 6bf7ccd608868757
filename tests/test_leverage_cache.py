"""`leverage.json` is keyed by the content it was computed from (issue 33.4): an arm retrained in
place (the same `final.ckpt` path, another learning rate) is measured again, an unchanged one is
reused, a hand-edited or foreign cache file is recomputed."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from guides_pl.experiments.experiment import arm_leverage, parse_experiment_config
from guides_pl.zoo.download import sha256_of


def _retrain(base: Path, data: Path, out: Path, lr: float) -> None:
    """The tiny GUIDES fine-tune of conftest's `tiny_guides_ckpt`, with learning rate `lr`, saved at `out`."""
    import lightning.pytorch as pl
    import torch

    from guides_pl.data import RobomimicDataModule
    from guides_pl.guidance.finetune import GuidanceFinetune

    torch.manual_seed(0)
    module = GuidanceFinetune(str(base), guidance="aem", aem={"d_aem": 8}, schedule_override=1, eta_budget=None, lr=lr)
    trainer = pl.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                         enable_model_summary=False, default_root_dir=str(out.parent), max_steps=4)
    trainer.fit(module, RobomimicDataModule(str(data), frame_stack=4, batch_size=16, train_filter_key=None,
                                            valid_filter_key=None))
    trainer.save_checkpoint(str(out))


@pytest.fixture
def arm(tiny_guides_ckpt, tmp_path):
    ckpt, data = tiny_guides_ckpt
    arm_dir = tmp_path / "exp" / "guides" / "seed_0"
    arm_dir.mkdir(parents=True)
    shutil.copy(ckpt, arm_dir / "final.ckpt")
    cfg = parse_experiment_config({"base_ckpt": str(ckpt.parent / "base.ckpt"), "arms": [{"name": "guides"}],
                                   "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                                            "init_args": {"paths": [str(data)]}}}, source=tmp_path / "exp.yaml")
    return cfg, arm_dir, ckpt, data


def test_retraining_in_place_with_another_lr_recomputes_the_leverage(arm):
    cfg, arm_dir, ckpt, data = arm
    final = arm_dir / "final.ckpt"
    first = arm_leverage(cfg, str(final), arm_dir)
    assert first["inputs"]["ckpt_sha256"] == sha256_of(final)
    assert arm_leverage(cfg, str(final), arm_dir) == first  # unchanged content: reused as it is

    _retrain(ckpt.parent / "base.ckpt", data, final, lr=0.5)  # same path, other weights
    second = arm_leverage(cfg, str(final), arm_dir)
    assert second["inputs"]["ckpt_sha256"] == sha256_of(final) != first["inputs"]["ckpt_sha256"]
    assert second["validation"] != first["validation"]  # measured on the new weights
    assert json.loads((arm_dir / "leverage.json").read_text())["inputs_digest"] == second["inputs_digest"]


def test_a_cache_file_from_elsewhere_or_edited_is_recomputed(arm):
    cfg, arm_dir, _, _ = arm
    final = str(arm_dir / "final.ckpt")
    (arm_dir / "leverage.json").write_text(json.dumps({"ckpt": final, "validation": {"forged": True}}))
    assert "forged" not in arm_leverage(cfg, final, arm_dir)["validation"]
    (arm_dir / "leverage.json").write_text("[1, 2")  # not JSON
    assert "all" in arm_leverage(cfg, final, arm_dir)["validation"]
