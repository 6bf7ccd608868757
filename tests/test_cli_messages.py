"""Issue 20 item 6: error messages that say what is wrong, where.

A robomimic checkpoint without `shape_metadata`, a folder given as a dataset, a bad value on the
command line (blamed on the argument, not on the config file), a wrong type deep in a config
(the full field named), and a mistyped dataset path (refused instead of collecting 50 demos)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
import yaml

from guides_pl.cli import main

BORING = {"model": {"class_path": "lightning.pytorch.demos.boring_classes.BoringModel"},
          "data": {"class_path": "lightning.pytorch.demos.boring_classes.BoringDataModule"},
          "trainer": {"max_epochs": 1, "logger": False, "enable_checkpointing": False}}
BCT = {"class_path": "guides_pl.policies.lightning_modules.BCTransformerModule",
       "init_args": {"config": {"context_length": 2, "embed_dim": 16, "num_layers": 1, "num_heads": 2}}}


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _err(capsys, *args: str) -> tuple[int, str]:
    rc = main(list(args))
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
    assert len(lines) == 1, lines
    return rc, lines[0]


def test_robomimic_checkpoint_without_shape_metadata_says_so(in_tmp: Path, capsys) -> None:
    from guides_pl.policies.checkpoint import CheckpointError, load_policy_module

    path = in_tmp / "model_epoch_20.pth"
    torch.save({"model": {"policy.x": torch.zeros(1)}, "config": "{}", "algo_name": "bc"}, path)
    with pytest.raises(CheckpointError, match=r"robomimic checkpoint .* without field\(s\) \['shape_metadata'\]"):
        load_policy_module(path)
    rc, line = _err(capsys, "evaluate", "--ckpt", str(path), "--episodes", "1", "--workers", "0")
    assert rc == 2 and "shape_metadata" in line and "neither" not in line


def test_a_directory_given_as_a_dataset(in_tmp: Path, capsys) -> None:
    folder = in_tmp / "data"
    folder.mkdir()
    rc, line = _err(capsys, "label", "--data", str(folder))
    assert rc == 2 and f"{folder}: is a directory, not an HDF5 file" in line
    cfg = in_tmp / "fit.yaml"
    cfg.write_text(yaml.safe_dump({"model": BCT, "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                                                          "init_args": {"paths": str(folder)}},
                                   "trainer": BORING["trainer"]}))
    rc, line = _err(capsys, "fit", "--config", str(cfg))
    assert rc == 2 and f"{folder}: is a directory, not an HDF5 file" in line


@pytest.mark.parametrize("args", [["--trainer.max_epochs=three"], ["--trainer.max_epochs", "three"]])
def test_a_bad_command_line_value_is_blamed_on_the_argument(in_tmp: Path, capsys, args: list[str]) -> None:
    cfg = in_tmp / "boring.yaml"
    cfg.write_text(yaml.safe_dump(BORING))
    rc, line = _err(capsys, "fit", "--config", str(cfg), *args)
    assert rc == 2 and "command line --trainer.max_epochs=three" in line and str(cfg) not in line
    assert os.listdir(in_tmp) == ["boring.yaml"]


@pytest.mark.parametrize("section, patch, field", [
    ("data", {"batch_size": "abc"}, "data.init_args.batch_size"),
    ("model", {"config": {"embed_dim": "sixteen"}}, "model.init_args.config.embed_dim"),
])
def test_a_wrong_nested_type_names_the_field(in_tmp: Path, capsys, section: str, patch: dict, field: str) -> None:
    doc = {"model": BCT, "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                                  "init_args": {"paths": "x.hdf5"}}, "trainer": BORING["trainer"]}
    init = doc[section]["init_args"]
    for k, v in patch.items():
        init[k] = {**init[k], **v} if isinstance(v, dict) else v
    cfg = in_tmp / "bad.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    rc, line = _err(capsys, "fit", "--config", str(cfg))
    assert rc == 2 and f"{cfg}: field {field}: Expected a <class 'int'>" in line


def test_a_mistyped_dataset_path_is_refused_not_collected(in_tmp: Path, capsys) -> None:
    shipped = Path(__file__).resolve().parents[1] / "configs"
    rc, line = _err(capsys, "fit", "--config", str(shipped / "data" / "lift_lowdim.yaml"),
                    "--config", str(shipped / "policy" / "bc_transformer_cpu.yaml"),
                    "--trainer.logger=false", "--trainer.max_steps=1", "--data.init_args.paths=data/lfit.hdf5")
    assert rc == 2 and "data/lfit.hdf5: no such file; collect_if_missing collects data/lift.hdf5 only" in line
    assert not (in_tmp / "data").exists()
