"""Issue 31 item 4: `fit` of the Instructor on a file without its camera images (a low-dim file)
is one line naming the file, the demo and the key, pointing at `guides-pl render`, before any
gradient step; a file without labels names `guides-pl label`."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from guides_pl.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _fit(capsys, data: Path) -> tuple[int, str]:
    rc = main(["fit", "--config", str(ROOT / "configs/instructor/tiny_lift.yaml"), "--data.init_args.data_path",
               str(data), "--trainer.logger", "false", "--trainer.enable_checkpointing", "false"])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    # (a bug would raise here: guides_pl.cli re-raises anything that is not an input error)
    assert len(lines) == 1, err[-3000:]
    return rc, lines[0]


def test_instructor_fit_on_a_low_dim_file_points_at_render(in_tmp: Path, capsys, lift_hdf5: Path) -> None:
    labeled = in_tmp / "lift_labeled.hdf5"
    shutil.copy(lift_hdf5, labeled)
    assert main(["label", "--data", str(labeled)]) == 0
    capsys.readouterr()
    rc, line = _fit(capsys, labeled)
    assert rc == 2
    for needle in (str(labeled), "data/demo_", "obs/agentview_image", "data.image_key", "a low-dim file",
                   f"guides-pl render --data {labeled} --cameras agentview"):
        assert needle in line, line
    assert not list(in_tmp.rglob("*.ckpt"))


def test_instructor_fit_on_an_unlabeled_file_points_at_label(in_tmp: Path, capsys, lift_hdf5_images: Path) -> None:
    rc, line = _fit(capsys, lift_hdf5_images)
    assert rc == 2
    for needle in (str(lift_hdf5_images), "instructions", f"guides-pl label --data {lift_hdf5_images}"):
        assert needle in line, line
