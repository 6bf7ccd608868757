"""Issue 20 item 4: validate before writing. `label` refuses the files `fit` refuses (it used to
write labels into them), and `fit` checks the action width against the file's environment."""

from __future__ import annotations

import hashlib
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from hdf5_defects import Spec, write_valid

from guides_pl.cli import main
from guides_pl.data import DatasetError, validate_file

SPEC = Spec(lengths=(6, 5, 4), object_dim=3, dtype="float32", image=False, masks=True, next_obs=True,
            description=True, instructions=False)


def _nan_obs(f: h5py.File) -> None:
    f["data/demo_1/obs/object"][2, 1] = np.nan


def _missing_actions(f: h5py.File) -> None:
    del f["data/demo_2/actions"]


def _mask_names_missing_demo(f: h5py.File) -> None:
    del f["mask/valid"]
    f["mask/valid"] = np.array([b"demo_0", b"demo_7"])


DEFECTS = {"nan_obs": (_nan_obs, "data/demo_1/obs/object"), "missing_actions": (_missing_actions, "data/demo_2/actions"),
           "mask_names_missing_demo": (_mask_names_missing_demo, "mask/valid")}


@pytest.mark.parametrize("defect", sorted(DEFECTS))
def test_label_refuses_what_fit_refuses_and_writes_nothing(tmp_path: Path, capsys, defect: str) -> None:
    path = tmp_path / "demos.hdf5"
    write_valid(path, SPEC, seed=0)
    apply, where = DEFECTS[defect]
    with h5py.File(path, "a") as f:
        apply(f)
    with pytest.raises(DatasetError):  # fit's validator
        validate_file(path)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    assert main(["label", "--data", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and where in err, err
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.hdf5"]


def test_a_labeled_file_passes_fit_s_validator(tmp_path: Path) -> None:
    path = tmp_path / "demos.hdf5"
    write_valid(path, SPEC, seed=0)
    assert main(["label", "--data", str(path)]) == 0
    validate_file(path, with_instructions=True)


def _with_action_width(path: Path, width: int) -> Path:
    write_valid(path, SPEC, seed=0)
    with h5py.File(path, "a") as f:
        for demo in ("demo_0", "demo_1", "demo_2"):
            n = f[f"data/{demo}/actions"].shape[0]
            del f[f"data/{demo}/actions"]
            f[f"data/{demo}/actions"] = np.zeros((n, width), np.float32)
    return path


@pytest.mark.parametrize("width", [5, 9, 7])
def test_fit_checks_the_action_width_against_env_args(tmp_path: Path, capsys, monkeypatch, width: int) -> None:
    monkeypatch.chdir(tmp_path)
    path = _with_action_width(tmp_path / f"lift_{width}.hdf5", width)
    cfg = tmp_path / "fit.yaml"
    cfg.write_text(yaml.safe_dump({
        "model": {"class_path": "guides_pl.policies.lightning_modules.BCTransformerModule",
                  "init_args": {"config": {"context_length": 2, "embed_dim": 16, "num_layers": 1, "num_heads": 2}}},
        "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                 "init_args": {"paths": str(path), "frame_stack": 2, "batch_size": 4}},
        "trainer": {"max_steps": 1, "logger": False, "enable_checkpointing": False, "enable_progress_bar": False,
                    "enable_model_summary": False, "limit_val_batches": 0, "default_root_dir": "run"}}))
    rc = main(["fit", "--config", str(cfg)])
    err = capsys.readouterr().err
    if width == 7:  # Lift with one Panda under OSC + gripper
        assert rc == 0, err
    else:
        assert rc == 2
        assert f"{path}: data/demo_0/actions: actions are {width} wide, the Lift env" in err and "takes 7" in err
