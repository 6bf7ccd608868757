"""`LeRobotDataModule`: a LeRobot v3 dataset folder as the robomimic path's windows.

The folder is converted once (:func:`guides_pl.data.convert.lerobot_to_hdf5`) into an HDF5 file in
the cache, named by a hash of the dataset's contents (its meta files' bytes, its data and video
files' names and sizes), and then read by :class:`RobomimicDataModule` itself: the same windows,
pad masks, train/valid split and training-split normalization as a robomimic file, by
construction. `guides-pl fit --data.class_path guides_pl.data.LeRobotDataModule
--data.init_args.root DIR ...` trains from it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from guides_pl.data.datamodule import RobomimicDataModule

_CACHE_SUBDIR = "lerobot"


def dataset_key(root: str | Path) -> str:
    """A content key of the dataset folder at `root` (changes when any of its files does)."""
    root = Path(root)
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file() and not p.name.startswith(".")):
        rel = path.relative_to(root).as_posix()
        h.update(rel.encode() + b"\0" + str(path.stat().st_size).encode() + b"\0")
        if rel.startswith("meta/"):
            h.update(path.read_bytes())
    return h.hexdigest()[:20]


def converted_path(root: str | Path, cache_dir: str | Path | None = None) -> Path:
    """Where the HDF5 conversion of `root` lives (`$GUIDES_PL_CACHE/lerobot/<name>-<key>.hdf5`)."""
    if cache_dir is None:
        from guides_pl.zoo.download import cache_dir as zoo_cache

        cache_dir = zoo_cache() / _CACHE_SUBDIR
    return Path(cache_dir).expanduser() / f"{Path(root).name}-{dataset_key(root)}.hdf5"


class LeRobotDataModule(RobomimicDataModule):
    """:class:`RobomimicDataModule` over a LeRobot v3 dataset folder.

    Args:
        root: the dataset folder (holding `meta/info.json`).
        cache_dir: where its HDF5 conversion goes (default: `$GUIDES_PL_CACHE/lerobot`).
        **kwargs: :class:`RobomimicDataModule`'s arguments (obs_keys, rgb_keys, frame_stack, ...);
            obs keys are the converted names (`observation.images.agentview` → `agentview_image`,
            `observation.state` → `state`, see :mod:`guides_pl.data.convert`).
    """

    def __init__(self, root: str, cache_dir: str | None = None, **kwargs: Any) -> None:
        from guides_pl.data.lerobot_format import read_info

        read_info(root)  # a folder that is not a LeRobot v3 dataset stops here, naming the field
        self.root = Path(root).expanduser()
        super().__init__(paths=str(converted_path(self.root, cache_dir)), **kwargs)

    def _convert(self) -> None:
        from guides_pl.data.convert import lerobot_to_hdf5

        target = self.paths[0]
        if not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            lerobot_to_hdf5(self.root, target, valid_fraction=self.split_ratio, split_seed=self.split_seed)

    def prepare_data(self) -> None:
        self._convert()
        super().prepare_data()

    def setup(self, stage: str | None = None) -> None:
        self._convert()  # a process that skipped prepare_data (the cache write is atomic)
        super().setup(stage)
