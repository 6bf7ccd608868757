"""Optional features and the pip extra that brings each one (bottom floor: stdlib only).

`pip install guides-pl` installs what training and evaluation need; a feature that only one
command uses comes with an extra, and importing it without that extra fails with a message that
names the extra instead of a bare `ModuleNotFoundError`.
"""

from __future__ import annotations

import importlib
from types import ModuleType

# import name -> (pip extra, distribution, what needs it)
EXTRAS: dict[str, tuple[str, str, str]] = {
    "faiss": ("reflector", "faiss-cpu", "the Reflector execution log's ANN index"),
    "sklearn": ("tsne", "scikit-learn", "the t-SNE plot of guidance embeddings (`guides-pl analyze tsne`)"),
    "imageio_ffmpeg": ("video", "imageio-ffmpeg", "rollout videos (`--video`)"),
    "ray": ("ray", "ray", "rollouts on a Ray cluster (`--backend ray`)"),
    "pyarrow": ("lerobot", "pyarrow", "LeRobot datasets' parquet files (`guides-pl convert`, LeRobotDataModule)"),
    "av": ("lerobot", "av", "LeRobot datasets' mp4 videos (`guides-pl convert`, LeRobotDataModule)"),
}


class MissingExtraError(ImportError):
    """An optional feature was used without the extra that installs it."""


def require(module: str) -> ModuleType:
    """Import `module` (a key of :data:`EXTRAS`), or raise :class:`MissingExtraError` naming its extra."""
    extra, dist, feature = EXTRAS[module]
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise MissingExtraError(
            f"{feature} needs {dist}: install it with `pip install 'guides-pl[{extra}]'` "
            f"(or `pip install {dist}`)"
        ) from err
