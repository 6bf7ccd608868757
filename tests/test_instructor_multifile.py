"""An Instructor trained on several labeled files (more demos / more tasks than the policy sees)."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import pytest

from guides_pl.instructor.dataset import InstructionDataset, InstructorDataModule
from guides_pl.instructor.label_cli import main as label_main


@pytest.fixture(scope="module")
def two_tasks(lift_hdf5_images: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("multi")
    a, b = root / "a.hdf5", root / "b.hdf5"
    shutil.copy(lift_hdf5_images, a)
    shutil.copy(lift_hdf5_images, b)
    with h5py.File(b, "r+") as f:
        f["data"].attrs["task_description"] = "lift the cube twice"
    for p in (a, b):
        assert label_main(["--data", str(p)]) == 0
    return a, b


def test_one_file_as_before(two_tasks: tuple[Path, Path]) -> None:
    a, _ = two_tasks
    dm = InstructorDataModule(str(a), val_fraction=0.5)
    dm.setup()
    assert isinstance(dm.train_set, InstructionDataset)


def test_several_files_concatenate_with_their_own_task_text(two_tasks: tuple[Path, Path]) -> None:
    a, b = two_tasks
    one = InstructorDataModule(str(a), val_fraction=0.5)
    one.setup()
    both = InstructorDataModule([str(a), str(b)], val_fraction=0.5)
    both.setup()
    assert len(both.train_set) == 2 * len(one.train_set) and len(both.val_set) == 2 * len(one.val_set)
    tasks = {both.train_set[i]["task"] for i in range(len(both.train_set))}
    assert tasks == {one.train_set[0]["task"], "lift the cube twice"}
    batch = next(iter(both.train_dataloader()))
    assert set(batch) >= {"image", "state", "task", "answer"}


def test_explicit_demo_lists_need_one_file(two_tasks: tuple[Path, Path]) -> None:
    a, b = two_tasks
    dm = InstructorDataModule([str(a), str(b)], train_demos=["demo_0"])
    with pytest.raises(ValueError, match="one file"):
        dm.setup()
    with pytest.raises(FileNotFoundError, match="nope.hdf5"):
        InstructorDataModule([str(a), str(a.parent / "nope.hdf5")]).setup()
