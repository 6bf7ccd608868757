"""Issue 31 item 4: `fit` ends by saying where its checkpoint went (and, for a GUIDES fine-tune,
the E_eta it trained); in a log (stderr not a terminal) its progress is plain periodic lines, and
the package's own bar prints a line every GUIDES_PL_PROGRESS_EVERY_S seconds, none twice."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml

from guides_pl.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _fit(tmp_path: Path, capsys, model: dict, data: dict, **trainer) -> tuple[int, str, str]:
    cfg = tmp_path / "fit.yaml"
    cfg.write_text(yaml.safe_dump({"model": model, "data": data, "trainer": {
        "accelerator": "cpu", "logger": False, "default_root_dir": str(tmp_path / "run"), "callbacks": [
            {"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
             "init_args": {"dirpath": str(tmp_path / "ckpts"), "save_last": True}},
            {"class_path": "lightning.pytorch.callbacks.RichProgressBar"}], **trainer}}))
    rc = main(["fit", "--config", str(cfg)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_fit_reports_its_checkpoint_and_logs_plain_progress(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("GUIDES_PL_PROGRESS_EVERY_S", "0")  # a line at every step
    rc, out, err = _fit(tmp_path, capsys, {"class_path": "lightning.pytorch.demos.boring_classes.BoringModel"},
                        {"class_path": "lightning.pytorch.demos.boring_classes.BoringDataModule"},
                        max_epochs=2, limit_train_batches=3, limit_val_batches=1)
    assert rc == 0, err[-2000:]
    last = tmp_path / "ckpts" / "last.ckpt"
    assert f"guides-pl fit: checkpoint last {last}" in out.splitlines()[-1] and last.is_file()
    lines = [ln for ln in err.splitlines() if ln.startswith(("train epoch", "validated epoch", "done epoch"))]
    assert [ln.split(" step ")[0] for ln in lines] == ["train epoch 1/2"] * 3 + ["validated epoch 1/2"] + \
        ["train epoch 2/2"] * 3 + ["validated epoch 2/2", "done epoch 2/2"]
    assert "\r" not in err and "\x1b" not in err and len(set(lines)) == len(lines)


def test_a_guides_fit_reports_its_E_eta(tmp_path: Path, capsys, tiny_guides_ckpt) -> None:
    ckpt, labeled = tiny_guides_ckpt
    model = {"class_path": "guides_pl.guidance.finetune.GuidanceFinetune", "init_args": {
        "base_ckpt": str(ckpt.with_name("base.ckpt")), "guidance": "aem", "aem": {"d_aem": 8},
        "schedule_fraction": 0.5, "base_epochs": 2, "eta_budget": None}}
    data = {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {
        "paths": str(labeled), "frame_stack": 4, "batch_size": 16, "train_filter_key": None,
        "valid_filter_key": None}}
    rc, out, err = _fit(tmp_path, capsys, model, data, max_epochs=7, limit_val_batches=0)
    assert rc == 0, err[-2000:]
    tail = out.splitlines()[-2:]
    assert tail[0].startswith(f"guides-pl fit: checkpoint last {tmp_path / 'ckpts' / 'last.ckpt'}")
    assert tail[1].startswith("guides-pl fit: E_eta = 1 epochs (fraction * E = 0.5 * 2 = 1.00")


SCRIPT = """
import time
from guides_pl.progress import ProgressBar
with ProgressBar("collect Lift", 3, unit="demos", fields="success {task.fields[rate]}",
                 initial_fields={"rate": "-"}) as bar:
    for k in range(3):
        time.sleep(0.3)
        bar.update(k + 1, rate=f"{k + 1}/{k + 1}")
"""


def test_the_package_bar_prints_periodic_lines_in_a_log() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "GUIDES_PL_PROGRESS_EVERY_S": "0.2"}
    run = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stderr.splitlines() == [f"collect Lift {k}/3 demos success {k}/{k} 0:00:0{k // 4}" for k in (1, 2, 3)]
