"""Data layer: robomimic HDF5 schema, validation, windowed datasets, normalization, DataModule.

`RobomimicDataModule` is imported lazily (it pulls in Lightning, ~5 s) so that `schema` and
`validate` stay cheap to import for the CLI and the writers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from guides_pl.data.normalization import KeyStats, NormalizationStats
from guides_pl.data.validate import DatasetError, FileMeta, validate_file

if TYPE_CHECKING:
    from guides_pl.data.datamodule import RobomimicDataModule
    from guides_pl.data.dataset import WindowDataset, collate_windows
    from guides_pl.data.lerobot_datamodule import LeRobotDataModule

__all__ = [
    "DatasetError",
    "FileMeta",
    "KeyStats",
    "LeRobotDataModule",
    "NormalizationStats",
    "RobomimicDataModule",
    "WindowDataset",
    "collate_windows",
    "validate_file",
]

_LAZY = {
    "RobomimicDataModule": "guides_pl.data.datamodule",
    "LeRobotDataModule": "guides_pl.data.lerobot_datamodule",
    "WindowDataset": "guides_pl.data.dataset",
    "collate_windows": "guides_pl.data.dataset",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'guides_pl.data' has no attribute {name!r}")
