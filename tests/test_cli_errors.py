"""Issue 20 item 3: the project's input errors reach the user as one line and exit code 2.

Every command goes through `guides_pl.cli.main`, whose one handler turns a `DatasetError`,
`CheckpointError`, `ZooError`, config error or a missing / non-HDF5 file (h5py's `OSError`) into
`guides-pl <command>: error: <file>: <what>`; `--debug` or GUIDES_PL_DEBUG=1 shows the traceback."""

from __future__ import annotations

import hashlib
import logging
import re
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml
from hdf5_defects import Spec, write_valid

from guides_pl.cli import main

SPEC = Spec(lengths=(5, 4), object_dim=3, dtype="float32", image=False, masks=False, next_obs=True,
            description=True, instructions=False)
FIT = {
    "model": {"class_path": "guides_pl.policies.lightning_modules.BCTransformerModule",
              "init_args": {"config": {"context_length": 2, "embed_dim": 16, "num_layers": 1, "num_heads": 2}}},
    "data": {"class_path": "guides_pl.data.RobomimicDataModule",
             "init_args": {"paths": "PATH", "frame_stack": 2, "batch_size": 4, "train_filter_key": None,
                           "valid_filter_key": None}},
    "trainer": {"max_steps": 1, "logger": False, "enable_checkpointing": False, "enable_progress_bar": False,
                "enable_model_summary": False, "default_root_dir": "run"},
}


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> Path:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("GUIDES_PL_DEBUG", raising=False)
    # Libraries' log handlers keep the stderr of the test that imported them (a closed capture).
    for logger in logging.root.manager.loggerDict.values():
        for h in getattr(logger, "handlers", []):
            if type(h) is logging.StreamHandler:
                h.stream = sys.stderr  # setStream would flush the closed one
    return tmp_path


def _run(capsys, *args: str) -> tuple[int, str]:
    rc = main(list(args))
    return rc, capsys.readouterr().err


def _one_clean_line(err: str, *needles: str) -> None:
    # A library log handler may still hold an earlier test's (closed) capture: logging reports that
    # as a "--- Logging error ---" block on stderr. It is the test harness's, not the command's.
    err = re.sub(r"--- Logging error ---\n.*?\nArguments: [^\n]*\n", "", err, flags=re.S)
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "Union subtypes" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def _random_bytes(path: Path) -> Path:
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    return path


def _truncated_hdf5(path: Path) -> Path:
    write_valid(path, SPEC, seed=0)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    return path


def _mismatched_lengths(path: Path) -> Path:
    write_valid(path, SPEC, seed=0)
    with h5py.File(path, "a") as f:
        x = f["data/demo_1/obs/robot0_eef_pos"][()]
        del f["data/demo_1/obs/robot0_eef_pos"]
        f["data/demo_1/obs/robot0_eef_pos"] = x[:2]
    return path


BAD_DATA = {"random_bytes": _random_bytes, "truncated": _truncated_hdf5}


@pytest.mark.parametrize("kind", sorted(BAD_DATA))
def test_fit_on_a_bad_dataset_is_one_line_and_exit_2(in_tmp: Path, capsys, kind: str) -> None:
    bad = BAD_DATA[kind](in_tmp / "bad.hdf5")
    cfg = in_tmp / "fit.yaml"
    FIT["data"]["init_args"]["paths"] = str(bad)
    cfg.write_text(yaml.safe_dump(FIT))
    rc, err = _run(capsys, "fit", "--config", str(cfg))
    assert rc == 2
    _one_clean_line(err, "guides-pl fit: error:", str(bad))


@pytest.mark.parametrize("kind, needles", [("random_bytes", ["not a readable HDF5 file"]),
                                           ("truncated", ["not a readable HDF5 file"]),
                                           ("mismatched", ["data/demo_1", "robot0_eef_pos"])])
def test_label_on_a_bad_file_is_one_line_and_exit_2(in_tmp: Path, capsys, kind: str, needles: list[str]) -> None:
    make = {**BAD_DATA, "mismatched": _mismatched_lengths}[kind]
    bad = make(in_tmp / "bad.hdf5")
    before = hashlib.sha256(bad.read_bytes()).hexdigest()
    rc, err = _run(capsys, "label", "--data", str(bad))
    assert rc == 2
    _one_clean_line(err, "guides-pl label: error:", str(bad), *needles)
    assert hashlib.sha256(bad.read_bytes()).hexdigest() == before


def _truncated_ckpt(path: Path) -> Path:
    torch.save({"guides_pl": {"kind": "base-policy"}, "state_dict": {"w": torch.zeros(1000)}}, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _foreign_ckpt(path: Path) -> Path:
    torch.save({"weights": torch.zeros(3)}, path)
    return path


@pytest.mark.parametrize("make, needle", [(_truncated_ckpt, "truncated or not a torch checkpoint"),
                                          (_random_bytes, "truncated or not a torch checkpoint"),
                                          (_foreign_ckpt, "neither a guides-pl checkpoint")])
def test_evaluate_on_an_unloadable_checkpoint_exits_2_and_writes_no_result(in_tmp: Path, capsys, make, needle) -> None:
    ckpt = make(in_tmp / "model.ckpt")
    rc, err = _run(capsys, "evaluate", "--ckpt", str(ckpt), "--episodes", "1", "--workers", "0", "--out", "out")
    assert rc == 2
    _one_clean_line(err, "guides-pl evaluate: error:", str(ckpt), needle)
    assert not (in_tmp / "out").exists()


def test_evaluate_zoo_entry_with_a_bad_checksum_is_one_line(in_tmp: Path, capsys, monkeypatch) -> None:
    blob = _foreign_ckpt(in_tmp / "shipped.ckpt")
    manifest = in_tmp / "manifest.yaml"
    manifest.write_text(yaml.safe_dump({"schema_version": 1, "entries": [{
        "name": "bad-sum", "kind": "base-policy", "architecture": "bc_transformer", "tasks": ["Lift"],
        "files": [{"name": "model.ckpt", "url": blob.name, "size": blob.stat().st_size, "sha256": "0" * 64}]}]}))
    monkeypatch.setenv("GUIDES_PL_MANIFEST", str(manifest))
    monkeypatch.setenv("GUIDES_PL_CACHE", str(in_tmp / "cache"))
    rc, err = _run(capsys, "evaluate", "--ckpt", "zoo:bad-sum", "--episodes", "1", "--workers", "0", "--out", "out")
    assert rc == 2
    _one_clean_line(err, "'bad-sum'", "does not match")
    assert not (in_tmp / "out").exists()


def test_a_bad_base_ckpt_in_a_guidance_config_names_the_cause(in_tmp: Path, capsys) -> None:
    data = in_tmp / "lift.hdf5"
    write_valid(data, SPEC, seed=0)
    cfg = in_tmp / "guides.yaml"
    cfg.write_text(yaml.safe_dump({
        "model": {"class_path": "guides_pl.guidance.finetune.GuidanceFinetune",
                  "init_args": {"base_ckpt": str(in_tmp / "runs" / "nope.ckpt"), "aem": {"d_aem": 8}}},
        "data": {**FIT["data"], "init_args": {**FIT["data"]["init_args"], "paths": str(data)}},
        "trainer": FIT["trainer"]}))
    rc, err = _run(capsys, "fit", "--config", str(cfg))
    assert rc == 2
    _one_clean_line(err, f"{in_tmp / 'runs' / 'nope.ckpt'}: no such checkpoint file", "GuidanceFinetune")


def test_debug_flag_and_env_show_the_traceback(in_tmp: Path, capsys, monkeypatch) -> None:
    from guides_pl.data.validate import DatasetError

    bad = _random_bytes(in_tmp / "bad.hdf5")
    with pytest.raises(DatasetError, match="not a readable HDF5 file"):
        main(["label", "--data", str(bad), "--debug"])
    monkeypatch.setenv("GUIDES_PL_DEBUG", "1")
    with pytest.raises(DatasetError):
        main(["label", "--data", str(bad)])
