"""The expert oracle labels with the labeler the training labels were made with."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from guides_pl.guidance.oracle import build_expert_oracle
from guides_pl.instructor.label_cli import main as label_main


@pytest.mark.parametrize("flags, expected", [([], "kinematic-v1"), (["--directions"], "kinematic-v1-dir")])
def test_the_oracle_reads_the_labeler_its_dataset_records(lift_hdf5: Path, tmp_path: Path, flags, expected):
    data = tmp_path / "labeled.hdf5"
    shutil.copy(lift_hdf5, data)
    assert label_main(["--data", str(data), *flags]) == 0
    oracle = build_expert_oracle(None, "next_action", str(data))
    assert oracle.labeler.name == expected
    assert build_expert_oracle({"labeler": "kinematic-v1"}, "next_action", str(data)).labeler.name == "kinematic-v1"
    with pytest.raises(ValueError, match="unknown expert oracle options"):
        build_expert_oracle({"labeller": "kinematic-v1"}, "next_action", str(data))
