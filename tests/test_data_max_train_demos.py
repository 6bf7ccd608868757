"""`max_train_demos`: a base given fewer demos than its file holds (issue 18's limited bases)."""

from __future__ import annotations

from pathlib import Path

import pytest

from guides_pl.data import RobomimicDataModule


def _demos(dm: RobomimicDataModule, ds) -> list[str]:
    return sorted({ds.store.demo_name[i] for i in ds.demo_ids.tolist()})


def test_first_n_training_demos_only(lift_hdf5: Path) -> None:
    full = RobomimicDataModule(str(lift_hdf5), frame_stack=3, batch_size=8, split_ratio=0.25)
    full.setup()
    few = RobomimicDataModule(str(lift_hdf5), frame_stack=3, batch_size=8, split_ratio=0.25, max_train_demos=1)
    few.setup()
    full_train = _demos(full, full.train_dataset)
    assert len(full_train) > 1
    assert _demos(few, few.train_dataset) == [full.train_dataset.store.demo_name[full.train_dataset.demo_ids[0]]]
    assert _demos(few, few.val_dataset) == _demos(full, full.val_dataset)  # validation unchanged
    assert len(few.train_dataset) < len(full.train_dataset)


def test_max_train_demos_must_be_positive(lift_hdf5: Path) -> None:
    with pytest.raises(ValueError, match="max_train_demos"):
        RobomimicDataModule(str(lift_hdf5), max_train_demos=0)
