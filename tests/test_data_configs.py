"""The shipped configs/data/*.yaml parse and build a RobomimicDataModule through jsonargparse."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import pytest
from jsonargparse import ArgumentParser

from guides_pl.data import RobomimicDataModule

# the robomimic-HDF5 configs; configs/data/lift_lerobot.yaml needs a LeRobot folder that exists and
# is built on a converted one in tests/test_lerobot_convert.py
CONFIGS = sorted(p for p in (Path(__file__).parents[1] / "configs" / "data").glob("*.yaml") if "lerobot" not in p.stem)


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_data_config_builds_module(path: Path) -> None:
    parser = ArgumentParser()
    parser.add_subclass_arguments(pl.LightningDataModule, "data")
    cfg = parser.parse_path(path)
    build = getattr(parser, "instantiate", None) or parser.instantiate_classes
    dm = build(cfg).data
    assert isinstance(dm, RobomimicDataModule)
    assert dm.collect_if_missing and dm.collect_if_missing["task"] == "Lift"  # fresh machines collect first
    assert dm.hparams["frame_stack"] == dm.frame_stack
    expected = {"lift_lowdim": (10, 1), "lift_image": (10, 1), "lift_diffusion": (2, 15)}  # (frame_stack, seq_length): DP windows T = 16
    assert (dm.frame_stack, dm.seq_length) == expected[path.stem]
    assert bool(dm.rgb_keys) == (path.stem == "lift_image")

