"""`label` refuses, before writing anything, a file whose actions are not the width `fit` accepts
(issue 33.11): it labeled 5-wide Lift actions in place, which `fit` then rejected. Both run one
check, `guides_pl.envs.action_width.check_file_action_width`."""

from __future__ import annotations

import hashlib
from pathlib import Path

import h5py
import numpy as np
import pytest
from hdf5_defects import Spec, write_valid

from guides_pl.cli import main
from guides_pl.data import DatasetError
from guides_pl.envs.action_width import check_file_action_width

SPEC = Spec(lengths=(6, 5, 4), object_dim=3, dtype="float32", image=False, masks=True, next_obs=True,
            description=True, instructions=False)


def _file(path: Path, width: int, demos: tuple[str, ...] | None = None) -> Path:
    """A valid Lift file (env_args of Lift) whose `actions` are `width` wide (in `demos`, default all)."""
    write_valid(path, SPEC, seed=0)
    with h5py.File(path, "r+") as f:
        for demo in demos or tuple(f["data"]):
            n = f[f"data/{demo}/actions"].shape[0]
            del f[f"data/{demo}/actions"]
            f[f"data/{demo}/actions"] = np.zeros((n, width), dtype=np.float32)
    return path


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("width", [5, 9])
def test_label_refuses_actions_fit_refuses_and_writes_nothing(tmp_path, capsys, width):
    path = _file(tmp_path / f"lift_{width}.hdf5", width)
    before = _sha(path)
    assert main(["label", "--data", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{path}: data/demo_0/actions: actions are {width} wide, the Lift env" in err[0], err
    assert "takes 7" in err[0]
    assert _sha(path) == before and sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_one_demo_of_another_width_is_named(tmp_path):
    path = _file(tmp_path / "lift_mixed.hdf5", 5, demos=("demo_2",))
    with pytest.raises(DatasetError, match=r"data/demo_2/actions: actions are 5 wide"):
        check_file_action_width(path)


def test_seven_wide_lift_actions_are_labeled(tmp_path, capsys):
    path = _file(tmp_path / "lift_7.hdf5", 7)
    check_file_action_width(path)
    assert main(["label", "--data", str(path)]) == 0
