"""Issue 20 item 7: every file a run writes stays under its run directory; `fast_dev_run` writes
none (Lightning's `ModelCheckpoint(save_last=True)` used to write `./checkpoints/last.ckpt` into
the working directory in `on_train_end`)."""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from guides_pl.cli import main

CONFIG = {
    "model": {"class_path": "lightning.pytorch.demos.boring_classes.BoringModel"},
    "data": {"class_path": "lightning.pytorch.demos.boring_classes.BoringDataModule"},
    "trainer": {"max_epochs": 1, "enable_progress_bar": False, "enable_model_summary": False,
                "logger": {"class_path": "lightning.pytorch.loggers.CSVLogger",
                           "init_args": {"save_dir": "runs", "name": "boring"}},
                "callbacks": [{"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                               "init_args": {"save_last": True, "every_n_epochs": 1}}]},
}


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_fast_dev_run_writes_no_checkpoint_into_the_working_directory(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "boring.yaml").write_text(yaml.safe_dump(CONFIG))
    assert main(["fit", "--config", "boring.yaml", "--trainer.fast_dev_run=true"]) == 0
    assert not (tmp_path / "checkpoints").exists()
    assert [f for f in _files(tmp_path) if f.endswith(".ckpt")] == []


def test_a_normal_run_writes_only_under_its_run_directory(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "boring.yaml").write_text(yaml.safe_dump(CONFIG))
    assert main(["fit", "--config", "boring.yaml", "--trainer.limit_train_batches=2",
                 "--trainer.limit_val_batches=1"]) == 0
    outside = [f for f in _files(tmp_path) if not f.startswith("runs" + os.sep) and f != "boring.yaml"]
    assert outside == []
    assert any(f.endswith("last.ckpt") for f in _files(tmp_path / "runs"))
