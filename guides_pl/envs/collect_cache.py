"""Never recollect what exists: a content-addressed cache of `guides-pl collect` outputs.

A collection's content depends only on (task, episodes, seed, cameras, image size, horizon,
valid fraction, variety) and on the code that produces it (see `guides_pl.envs.collect`), not
on the number of workers. The cache key is the SHA-256 of those arguments plus a code version:
the hash of the scripted experts' sources, the collection and episode code, the env factory,
the HDF5 writer, and the robosuite / MuJoCo versions. Any change to them gives a new key, so a
stale file is never reused.

Entries live in `<cache>/collect/<task>_<episodes>ep_seed<seed>_<key[:16]>.hdf5`, where
`<cache>` is `$GUIDES_PL_CACHE` or the user cache folder (as for the zoo). The key is also
stored in the file (`data.attrs["collect_key"]`), and an entry is reused only when its stored
key and demo count match. Entries are copies, never links: `guides-pl label` writes into its
file in place and must not change the cache.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from functools import lru_cache
from pathlib import Path
from typing import Any

from guides_pl.atomic import atomic_output
from guides_pl.data import schema

log = logging.getLogger(__name__)

CACHE_ENV = "GUIDES_PL_CACHE"
ATTR_COLLECT_KEY = "collect_key"
ATTR_COLLECT_ARGS = "collect_args"
_ENVS = Path(__file__).resolve().parent
_DATA = _ENVS.parent / "data"
# the code a collected file depends on
_CODE = [*sorted((_ENVS / "experts").glob("*.py")), _ENVS / "collect.py", _ENVS / "episode.py", _ENVS / "factory.py",
         _ENVS / "tasks.py", _ENVS / "render_contexts.py", _DATA / "hdf5_writer.py", _DATA / "schema.py"]


def collect_cache_dir() -> Path:
    """`$GUIDES_PL_CACHE/collect`, else the platform's user cache folder + `/collect`."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser() / "collect"
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("guides-pl")) / "collect"


@lru_cache(maxsize=1)
def code_version() -> str:
    """SHA-256 over the sources a collection depends on and the simulator versions."""
    import mujoco
    import robosuite

    h = hashlib.sha256()
    for path in _CODE:
        if path.is_file():
            h.update(path.relative_to(_ENVS.parent).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    h.update(f"robosuite={robosuite.__version__};mujoco={mujoco.__version__}".encode())
    return h.hexdigest()


def collect_args(task: str, n_episodes: int, seed: int = 0, cameras: tuple[str, ...] = (), image_size: int = 84,
                 horizon: int | None = None, valid_fraction: float = 0.1, variety: float = 1.0) -> dict[str, Any]:
    """The arguments that decide a collection's content (not `workers`, not `progress`)."""
    return {"task": task, "episodes": int(n_episodes), "seed": int(seed), "cameras": list(cameras),
            "image_size": int(image_size),
            "horizon": horizon, "valid_fraction": float(valid_fraction), "variety": float(variety)}


def collect_key(args: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps({**args, "code": code_version()}, sort_keys=True).encode()).hexdigest()


def stored_key(path: Path, n_episodes: int | None = None) -> str | None:
    """The collect key stored in an HDF5 file, or None (no file, unreadable, no key, wrong count)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            data = f[schema.DATA_GROUP]
            key = data.attrs.get(ATTR_COLLECT_KEY)
            n = sum(1 for k in data if k.startswith("demo_"))
    except (OSError, KeyError):
        return None
    if key is None or (n_episodes is not None and n != n_episodes):
        return None
    return key.decode() if isinstance(key, bytes) else str(key)


def _copy(src: Path, dst: Path) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(dst, tag="copy") as tmp:
        shutil.copyfile(src, tmp)
    return dst


def cached_collect(task: str, n_episodes: int, out_path: str | Path, seed: int = 0, workers: int = 1,
                   cameras: tuple[str, ...] = (), image_size: int = 84, horizon: int | None = None,
                   valid_fraction: float = 0.1, progress: bool = True, variety: float = 1.0,
                   cache_dir: str | Path | None = None) -> tuple[Path, str]:
    """`collect(...)` unless its output exists: returns (out_path, how).

    how: "exists" (out_path already holds this collection), "cache" (copied from the cache) or
    "collected" (collected now and stored in the cache).
    """
    from guides_pl.envs.collect import collect

    out = Path(out_path)
    args = collect_args(task, n_episodes, seed, tuple(cameras), image_size, horizon, valid_fraction, variety)
    key = collect_key(args)
    if stored_key(out, n_episodes) == key:
        return out, "exists"
    root = Path(cache_dir) if cache_dir is not None else collect_cache_dir()
    entry = root / f"{task}_{n_episodes}ep_seed{seed}_{key[:16]}.hdf5"
    if entry.is_file():
        if stored_key(entry, n_episodes) == key:
            return _copy(entry, out), "cache"
        log.warning("%s: unreadable or not this collection's key; collecting again", entry)
    collect(task, n_episodes, out, seed=seed, workers=workers, cameras=tuple(cameras), image_size=image_size,
            horizon=horizon, valid_fraction=valid_fraction, progress=progress, variety=variety,
            extra_attrs={ATTR_COLLECT_KEY: key, ATTR_COLLECT_ARGS: json.dumps(args, sort_keys=True)})
    try:
        _copy(out, entry)
    except OSError as err:  # a read-only or full cache must not fail a finished collection
        log.warning("could not store %s in the collect cache (%s)", out, err)
    return out, "collected"
