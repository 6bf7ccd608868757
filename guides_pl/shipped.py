"""The data that ships with the package: `configs/` and `model_zoo/`.

In git they sit at the top of the repository (the paths a checkout's docs and users type); a
built wheel carries them inside the package as `guides_pl/configs` and `guides_pl/model_zoo`
(setup.py). Both are read through :func:`shipped_dir`, which finds them in either place.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

NAMES = ("configs", "model_zoo")
# top-level folder of a checkout: guides_pl/shipped.py -> the repository root
_CHECKOUT = Path(__file__).resolve().parents[1]


def shipped_dir(name: str) -> Path | None:
    """The folder `name` ("configs" or "model_zoo") of this installation, None if it has none.

    An installed wheel's package data (importlib.resources) comes first, then a checkout's top
    level (a source tree or an editable install). Callers need real paths (jsonargparse opens
    `--config` files by name), which every installer that unpacks wheels gives."""
    if name not in NAMES:
        raise ValueError(f"shipped data is one of {NAMES}, got {name!r}")
    packaged = resources.files("guides_pl") / name
    if packaged.is_dir():
        return Path(str(packaged))
    local = _CHECKOUT / name
    return local if local.is_dir() else None


def shipped_config(relative: str | Path) -> Path | None:
    """A shipped config by its path in a checkout (`configs/trainer/cpu.yaml` or
    `trainer/cpu.yaml`); None when this installation has no such file."""
    parts = Path(relative).parts
    if parts and parts[0] == "configs":
        parts = parts[1:]
    root = shipped_dir("configs")
    if root is None or not parts or ".." in parts:
        return None
    path = root.joinpath(*parts)
    return path if path.is_file() else None
