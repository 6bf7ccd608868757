"""Split a file's `object` observation into robosuite's named object observables.

robomimic (and our collector before this module) stores robosuite's `object-state` as one vector
`obs/object` (D_obj,), the concatenation of the task's object observables in the order robosuite
registers them, e.g. Stack's `cubeA_pos (3) | cubeA_quat (4) | cubeB_pos (3) | cubeB_quat (4) |
cubeA_to_cubeB (3) | gripper_to_cubeA (3) | gripper_to_cubeB (3)`. A policy that may see part
of the scene (a *partly blind* policy: the cube it picks, not the cube it stacks on) needs those
parts as keys of their own. `RobosuiteEnv` gives them at rollout time under robosuite's names;
`add_object_keys` writes the same slices into an existing file, for `obs` and `next_obs` of every
demo, so a policy trained on them finds the same keys in the env.

The layout is read from the env itself (robosuite's active observables of modality "object", in
registration order) and checked against `object-state` on a reset, so a task whose observables
do not concatenate to `object` is refused rather than sliced wrongly.

    guides-pl object-keys --data stack.hdf5 [--keys cubeA_pos cubeA_quat gripper_to_cubeA]
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np

from guides_pl.atomic import atomic_edit
from guides_pl.data.schema import OBJECT

__all__ = ["ObjectKeysError", "add_object_keys", "object_layout"]


class ObjectKeysError(ValueError):
    """A file `object-keys` cannot split; the message names the file and the field."""


def object_layout(env_args: dict, seed: int = 0) -> dict[str, tuple[int, int]]:
    """{observable name: (start, stop)} of robosuite's `object-state` for the env `env_args` builds.

    Raises ValueError when the named observables do not concatenate to `object-state` (then the
    file's `object` cannot be split by name)."""
    from guides_pl.envs.factory import make_env

    env = make_env(env_args, camera=None, seed=seed)
    try:
        env.reset(seed=seed)
        raw = env.env._get_observations(force_update=True)
        names = [name for name, ob in env.env._observables.items()
                 if ob.modality == "object" and ob.is_enabled() and ob.is_active()]
        layout: dict[str, tuple[int, int]] = {}
        start = 0
        for name in names:
            size = int(np.asarray(raw[name]).size)
            layout[name] = (start, start + size)
            start += size
        whole = np.asarray(raw["object-state"], dtype=np.float64)
        parts = np.concatenate([np.asarray(raw[n], dtype=np.float64).reshape(-1) for n in names]) if names else whole[:0]
        if parts.shape != whole.shape or not np.array_equal(parts, whole):
            raise ValueError(f"{env.env_name}: the object observables {names} do not concatenate to object-state "
                             f"({parts.size} vs {whole.size} values)")
        return layout
    finally:
        env.close()


def add_object_keys(path: str | Path, keys: Sequence[str] | None = None) -> list[str]:
    """Write `obs/<name>` and `next_obs/<name>` (T, d) float64 for each object observable `name`
    (all of them, or `keys`) into every demo of the robomimic HDF5 at `path`.

    The file is edited through a copy and renamed over the original when done, so a failure
    leaves the original as it was. Keys already present with the same values are left alone.
    Returns the names written."""
    path = Path(path)
    env_args, widths = _read_layout_inputs(path)
    demos = list(widths)
    try:
        full = dict(_cached_layout(json.dumps(env_args, sort_keys=True)))
    except (ValueError, KeyError, TypeError, AssertionError) as err:  # robosuite's word for a bad env
        raise ObjectKeysError(f"{path}: data/@env_args: cannot build its env ({' '.join(str(err).split())})") from err
    layout = full
    if keys is not None:
        unknown = [k for k in keys if k not in layout]
        if unknown:
            raise ObjectKeysError(f"{path}: {env_args['env_name']} has no object observable {unknown}; it has {list(layout)}")
        layout = {k: layout[k] for k in keys}
    total = max((stop for _, stop in full.values()), default=0)
    for demo, width in widths.items():
        if width != total:
            raise ObjectKeysError(f"{path}: data/{demo}/obs/{OBJECT} has {width} values per step, {env_args['env_name']}'s "
                                  f"object-state has {total}: the file was not written by this env")
    with h5py.File(path, "r") as f:
        todo = [(demo, group) for demo in demos for group in ("obs", "next_obs")
                if f"data/{demo}/{group}/{OBJECT}" in f and not _holds(f[f"data/{demo}/{group}"], layout)]
    if not todo:  # every key already there with the right values: no copy of the file
        return list(layout)
    with atomic_edit(path, tag="object-keys") as tmp, h5py.File(tmp, "r+") as f:
        for demo, group in todo:
            g = f[f"data/{demo}/{group}"]
            whole = g[OBJECT][()]
            for name, (a, b) in layout.items():
                part = np.ascontiguousarray(whole[:, a:b], dtype=np.float64)
                if name in g:
                    if _equal(g[name], part):
                        continue
                    del g[name]
                g.create_dataset(name, data=part)
    return list(layout)


@functools.lru_cache(maxsize=8)
def _cached_layout(env_json: str) -> tuple[tuple[str, tuple[int, int]], ...]:
    """`object_layout` once per env description and process (building a robosuite env takes seconds)."""
    return tuple(object_layout(json.loads(env_json)).items())


def _read_layout_inputs(path: Path) -> tuple[dict, dict[str, int]]:
    """(env_args, {demo: width of obs/object}) of a robomimic file; ObjectKeysError naming the
    field for anything else (not HDF5, no env_args, a demo or `object` of the wrong kind)."""
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError as err:
        raise ObjectKeysError(f"{path}: no such file") from err
    except OSError as err:
        raise ObjectKeysError(f"{path}: not a readable HDF5 file ({' '.join(str(err).split())})") from err
    with f:
        data = f.get("data")
        if not isinstance(data, h5py.Group) or "env_args" not in data.attrs:
            raise ObjectKeysError(f"{path}: no data/@env_args (not a robomimic dataset)")
        raw = data.attrs["env_args"]
        try:
            env_args = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
        except (ValueError, UnicodeDecodeError) as err:
            raise ObjectKeysError(f"{path}: data/@env_args is not JSON ({err})") from err
        if not isinstance(env_args, dict) or not isinstance(env_args.get("env_name"), str):
            raise ObjectKeysError(f"{path}: data/@env_args: expected a mapping with an 'env_name' string")
        if not isinstance(env_args.get("env_kwargs", {}), dict):
            raise ObjectKeysError(f"{path}: data/@env_args.env_kwargs: expected a mapping")
        widths: dict[str, int] = {}
        for demo in sorted(data.keys(), key=lambda d: (len(d), d)):
            try:
                g = data[demo]
            except KeyError:  # a dangling link
                g = None
            if not isinstance(g, h5py.Group):
                raise ObjectKeysError(f"{path}: data/{demo} is not a demo group")
            for group in ("obs", "next_obs"):
                ob = g.get(f"{group}/{OBJECT}")
                if ob is None and group == "next_obs":
                    continue
                if not isinstance(ob, h5py.Dataset):
                    raise ObjectKeysError(f"{path}: data/{demo}/{group}/{OBJECT} is missing (nothing to split)")
                if ob.ndim != 2 or ob.dtype.kind not in "fiu":
                    raise ObjectKeysError(f"{path}: data/{demo}/{group}/{OBJECT}: expected numbers of shape (T, D), "
                                          f"got {ob.dtype} {ob.shape}")
                if widths.setdefault(demo, int(ob.shape[-1])) != ob.shape[-1]:
                    raise ObjectKeysError(f"{path}: data/{demo}/obs/{OBJECT} has {widths[demo]} values per step, "
                                          f"data/{demo}/{group}/{OBJECT} {ob.shape[-1]}")
    if not widths:
        raise ObjectKeysError(f"{path}: data holds no demos (nothing to split)")
    return env_args, widths


def _equal(dataset: h5py.Dataset, part: np.ndarray) -> bool:
    return isinstance(dataset, h5py.Dataset) and dataset.shape == part.shape and np.array_equal(dataset[()], part)


def _holds(group: h5py.Group, layout: dict[str, tuple[int, int]]) -> bool:
    """Whether `group` already has every named slice of its `object` with the same values."""
    whole = group[OBJECT][()]
    return all(name in group and _equal(group[name], whole[:, a:b]) for name, (a, b) in layout.items())


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="guides-pl object-keys", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, nargs="+", help="robomimic HDF5 file(s) to edit in place (atomically)")
    p.add_argument("--keys", nargs="*", default=None, help="observables to write (default: all of the task's)")
    args = p.parse_args(argv)
    for path in args.data:
        try:
            names = add_object_keys(path, args.keys)
        except ObjectKeysError as err:
            print(f"guides-pl object-keys: {' '.join(str(err).split())}", file=sys.stderr)
            return 2
        print(f"{path}: wrote obs/next_obs keys {', '.join(names)}")
    return 0
