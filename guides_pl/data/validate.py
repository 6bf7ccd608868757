"""Checks on robomimic HDF5 files: one clear `DatasetError` naming the file, demo and key.

Files are only ever opened read-only (`"r"`): reading a dataset never modifies it. Optional parts
of the robomimic layout (`next_obs`, `states`, `rewards`, `dones`, `mask`, `num_samples`,
`task_description`, extra attributes) are tolerated; what training needs is checked strictly.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from guides_pl.data import schema


class DatasetError(ValueError):
    """A dataset that cannot be used as is; `file`, `demo` and `key` locate the problem."""

    def __init__(self, message: str, *, file: str | Path, demo: str | None = None, key: str | None = None):
        self.file, self.demo, self.key = str(file), demo, key
        where = "/".join(p for p in (schema.DATA_GROUP if demo else None, demo, key) if p)
        self.message = message
        super().__init__(f"{self.file}: {where + ': ' if where else ''}{message}")

    def __reduce__(self) -> tuple:  # picklable across worker processes despite keyword-only fields
        return (_rebuild_error, (self.message, self.file, self.demo, self.key))


def _rebuild_error(message: str, file: str, demo: str | None, key: str | None) -> DatasetError:
    return DatasetError(message, file=file, demo=demo, key=key)


def open_readonly(path: str | Path) -> h5py.File:
    """Open an HDF5 file read-only; a missing, truncated or non-HDF5 file raises `DatasetError`."""
    path = Path(path)
    if path.is_dir():
        raise DatasetError("is a directory, not an HDF5 file (give the .hdf5 file inside it)", file=path)
    if not path.is_file():
        raise DatasetError("no such file", file=path)
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise DatasetError(f"not a readable HDF5 file ({err})", file=path) from err


@dataclass
class FileMeta:
    """What a file says about itself (no frame data).

    Attributes:
        demos: demo names in robomimic's order (demo_0, demo_1, ..., demo_10).
        masks: {filter key: demo names}, empty when the file has no `mask` group.
        task_description: the `data` attribute, or derived from env_args' env_name.
    """

    path: Path
    env_args: dict[str, Any]
    env_name: str
    task_description: str
    demos: list[str]
    masks: dict[str, list[str]] = field(default_factory=dict)
    has_instructions: bool = False


def _decode(x: Any, path: str | Path, what: str, key: str | None = None) -> str:
    """Text of an attribute or string-array element; undecodable bytes raise `DatasetError`."""
    if not isinstance(x, bytes | np.bytes_):
        return str(x)
    try:
        return x.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DatasetError(f"{what} is not UTF-8 text ({err.reason} at byte {err.start})", file=path,
                           key=key) from err


def _is_real(dtype: np.dtype, allow_bool: bool = False) -> bool:
    """Integer or floating point (complex, strings, compound types are not training data)."""
    return (np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)
            or (allow_bool and dtype == np.bool_))


def _count(raw: Any) -> int | None:
    """A non-negative integer attribute (int or integral float, possibly a 1-element array), else None."""
    value = np.asarray(raw)
    if value.size != 1 or not _is_real(value.dtype):
        return None
    x = value.reshape(()).item()
    return int(x) if np.isfinite(x) and x >= 0 and x == int(x) else None


def _dataset(grp: h5py.Group, key: str, path: str | Path, demo: str, where: str | None = None) -> h5py.Dataset:
    """`grp[key]`, which must exist and be a dataset (not a group), else `DatasetError`."""
    if key not in grp:
        raise DatasetError("missing dataset", file=path, demo=demo, key=where or key)
    ds = grp[key]
    if not isinstance(ds, h5py.Dataset):
        raise DatasetError(f"expected a dataset, got {type(ds).__name__}", file=path, demo=demo, key=where or key)
    return ds


def describe_task(env_name: str) -> str:
    """The task description for an env name (:mod:`guides_pl.data.tasks`), else the name."""
    from guides_pl.data.tasks import task_description

    try:
        return str(task_description(env_name))
    except (KeyError, ValueError):
        return env_name


def read_file_meta(f: h5py.File, path: str | Path) -> FileMeta:
    """Read env_args, demo list, masks and task description; raise `DatasetError` if unusable."""
    if schema.DATA_GROUP not in f or not isinstance(f[schema.DATA_GROUP], h5py.Group):
        raise DatasetError(f"missing group '{schema.DATA_GROUP}'", file=path)
    data = f[schema.DATA_GROUP]
    if schema.ATTR_ENV_ARGS not in data.attrs:
        raise DatasetError(f"missing attribute {schema.DATA_GROUP}.attrs['{schema.ATTR_ENV_ARGS}']", file=path)
    try:
        env_args = json.loads(_decode(data.attrs[schema.ATTR_ENV_ARGS], path, f"attribute '{schema.ATTR_ENV_ARGS}'"))
    except json.JSONDecodeError as err:
        raise DatasetError(f"attribute '{schema.ATTR_ENV_ARGS}' is not valid JSON ({err})", file=path) from err
    if not isinstance(env_args, dict) or not isinstance(env_args.get(schema.ENV_NAME), str):
        raise DatasetError(f"attribute '{schema.ATTR_ENV_ARGS}' has no '{schema.ENV_NAME}' string", file=path)
    env_name = env_args[schema.ENV_NAME]
    if schema.ATTR_TASK_DESCRIPTION in data.attrs:
        task = _decode(data.attrs[schema.ATTR_TASK_DESCRIPTION], path, f"attribute '{schema.ATTR_TASK_DESCRIPTION}'")
    else:  # robomimic-written files carry no description
        task = describe_task(env_name)

    demos = []
    for k in data:
        obj = data.get(k)
        if obj is None:  # a soft or external link to nothing
            link = data.get(k, getlink=True)
            raise DatasetError(f"broken link to {getattr(link, 'path', link)!r}", file=path, demo=k)
        if isinstance(obj, h5py.Group):
            demos.append(k)
    demos.sort(key=schema.demo_sort_key)
    if not demos:
        raise DatasetError(f"group '{schema.DATA_GROUP}' holds no demos", file=path)

    masks: dict[str, list[str]] = {}
    if schema.MASK_GROUP in f:
        if not isinstance(f[schema.MASK_GROUP], h5py.Group):
            raise DatasetError("must be a group of filter keys", file=path, key=schema.MASK_GROUP)
        known = set(demos)
        for name, ds in f[schema.MASK_GROUP].items():
            where = f"{schema.MASK_GROUP}/{name}"
            if not isinstance(ds, h5py.Dataset):
                raise DatasetError("filter key must be a dataset of demo names", file=path, key=where)
            names = [_decode(x, path, "demo name", where) for x in np.asarray(ds[()]).reshape(-1)]
            unknown = [n for n in names if n not in known]
            if unknown:
                raise DatasetError(f"filter key lists demos that do not exist: {unknown[:5]}", file=path, key=where)
            masks[name] = sorted(names, key=schema.demo_sort_key)
    has_instr = all(isinstance(data[d].get(schema.INSTRUCTIONS_GROUP), h5py.Group) for d in demos)
    return FileMeta(Path(path), env_args, env_name, task, demos, masks, has_instr)


def check_demo(
    f: h5py.File,
    path: str | Path,
    demo: str,
    low_dim_keys: Sequence[str],
    rgb_keys: Sequence[str],
    with_instructions: bool = False,
) -> int:
    """Check one demo's layout, dtypes and lengths from metadata only; return its length N."""
    grp = f[schema.DATA_GROUP][demo]
    actions = _dataset(grp, schema.KEY_ACTIONS, path, demo)
    if actions.ndim != 2 or not _is_real(actions.dtype):
        raise DatasetError(
            f"expected numeric (N, A) actions, got {actions.dtype} {actions.shape}",
            file=path,
            demo=demo,
            key=schema.KEY_ACTIONS,
        )
    n = actions.shape[0]
    if n == 0:
        raise DatasetError("demo has zero steps", file=path, demo=demo, key=schema.KEY_ACTIONS)
    if schema.ATTR_NUM_SAMPLES in grp.attrs:
        count = _count(grp.attrs[schema.ATTR_NUM_SAMPLES])
        if count is None:
            shown = " ".join(repr(grp.attrs[schema.ATTR_NUM_SAMPLES]).split())[:60]  # one line
            raise DatasetError(f"attribute is not a step count: {shown}", file=path, demo=demo,
                               key=schema.ATTR_NUM_SAMPLES)
        if count != n:
            raise DatasetError(f"attribute num_samples={count} but actions has {n} steps", file=path, demo=demo,
                               key=schema.KEY_ACTIONS)
    if schema.KEY_OBS not in grp or not isinstance(grp[schema.KEY_OBS], h5py.Group):
        raise DatasetError("missing group", file=path, demo=demo, key=schema.KEY_OBS)
    obs = grp[schema.KEY_OBS]
    for key in (*low_dim_keys, *rgb_keys):
        where = f"{schema.KEY_OBS}/{key}"
        if key not in obs:
            raise DatasetError(f"missing observation key (file has {sorted(obs)})", file=path, demo=demo, key=where)
        ds = _dataset(obs, key, path, demo, where)
        if ds.shape is None or ds.shape[:1] != (n,):  # shape None: an empty (null) dataspace
            raise DatasetError(
                f"has {ds.shape[0] if ds.ndim else 0} steps but actions has {n}", file=path, demo=demo, key=where
            )
        if key in rgb_keys:
            if ds.dtype != np.uint8:
                raise DatasetError(f"image must be uint8, got {ds.dtype}", file=path, demo=demo, key=where)
            if ds.ndim != 4 or ds.shape[-1] != schema.IMAGE_CHANNELS:
                raise DatasetError(
                    f"image must be (N, H, W, 3), got {ds.shape}", file=path, demo=demo, key=where
                )
        elif not _is_real(ds.dtype, allow_bool=True):
            raise DatasetError(f"low-dim key must be real numbers, got {ds.dtype}", file=path, demo=demo, key=where)
    if with_instructions:
        labels = grp.get(schema.INSTRUCTIONS_GROUP)
        if not isinstance(labels, h5py.Group):
            what = "missing group" if labels is None else f"expected a group, got {type(labels).__name__}"
            raise DatasetError(what, file=path, demo=demo, key=schema.INSTRUCTIONS_GROUP)
        for key in (schema.KEY_CONDITION, schema.KEY_NEXT_ACTION):
            where = f"{schema.INSTRUCTIONS_GROUP}/{key}"
            ds = _dataset(labels, key, path, demo, where)
            if ds.shape != (n,):
                raise DatasetError(f"has shape {ds.shape}, expected ({n},)", file=path, demo=demo, key=where)
    return n


def check_finite(x: np.ndarray, path: str | Path, demo: str, key: str) -> None:
    """Raise `DatasetError` at the first NaN/Inf in a float array (N, ...)."""
    if not np.issubdtype(x.dtype, np.floating):
        return
    bad = ~np.isfinite(x)
    if bad.any():
        step = int(np.argwhere(bad)[0][0])
        raise DatasetError(
            f"{int(bad.sum())} non-finite value(s) (NaN/Inf), first at step {step}", file=path, demo=demo, key=key
        )


def check_shape_consistency(shapes: dict[str, tuple[tuple[int, ...], str, str]], key: str, shape: tuple[int, ...],
                            path: str | Path, demo: str) -> None:
    """All demos (of all files) must agree on a key's per-frame shape, or batches cannot stack."""
    if key not in shapes:
        shapes[key] = (shape, str(path), demo)
        return
    ref, ref_path, ref_demo = shapes[key]
    if ref != shape:
        raise DatasetError(
            f"per-step shape {shape} differs from {ref} in {ref_path} ({ref_demo})", file=path, demo=demo, key=key
        )


def split_demos(
    meta: FileMeta,
    train_filter_key: str | None,
    valid_filter_key: str | None,
    split_ratio: float,
    split_seed: int,
) -> tuple[list[str], list[str]]:
    """Train/valid demo names: the file's filter keys, or a seeded split when it has no `mask` group."""
    if not meta.masks:
        if train_filter_key is None and valid_filter_key is None:
            return list(meta.demos), []
        # Like robomimic's split_train_val.py (int(ratio * n) validation demos), but seeded per call.
        rng = np.random.default_rng(split_seed)
        n_val = int(split_ratio * len(meta.demos))
        if split_ratio > 0 and len(meta.demos) > 1:
            n_val = max(n_val, 1)
        perm = rng.permutation(len(meta.demos))
        val = {meta.demos[i] for i in perm[:n_val]}
        return [d for d in meta.demos if d not in val], [d for d in meta.demos if d in val]

    if train_filter_key is not None and train_filter_key not in meta.masks:
        raise DatasetError(f"no filter key '{train_filter_key}' (file has {sorted(meta.masks)})", file=meta.path,
                           key=f"{schema.MASK_GROUP}/{train_filter_key}")
    valid: list[str] = []
    if valid_filter_key is not None:
        if valid_filter_key in meta.masks:
            valid = list(meta.masks[valid_filter_key])
        else:
            warnings.warn(f"{meta.path}: no filter key '{valid_filter_key}' (file has {sorted(meta.masks)}); "
                          "no validation split", stacklevel=2)
    if train_filter_key is None:  # every demo not held out for validation
        held_out = set(valid)
        return [d for d in meta.demos if d not in held_out], valid
    return list(meta.masks[train_filter_key]), valid


def validate_file(
    path: str | Path,
    obs_keys: Sequence[str] | None = None,
    rgb_keys: Sequence[str] = (),
    with_instructions: bool = False,
) -> FileMeta:
    """Full check of a file for training: layout, lengths, dtypes, shapes and finite values.

    Args:
        obs_keys: low-dim keys to require (default `schema.DEFAULT_LOW_DIM_KEYS`).
        rgb_keys: image keys to require, each (N, H, W, 3) uint8.

    Raises:
        DatasetError: at the first problem, naming file, demo and key.
    """
    low_dim = list(schema.DEFAULT_LOW_DIM_KEYS if obs_keys is None else obs_keys)
    shapes: dict[str, tuple[tuple[int, ...], str, str]] = {}
    with open_readonly(path) as f:
        meta = read_file_meta(f, path)
        for demo in meta.demos:
            check_demo(f, path, demo, low_dim, rgb_keys, with_instructions)
            grp = f[schema.DATA_GROUP][demo]
            for key in (schema.KEY_ACTIONS, *(f"{schema.KEY_OBS}/{k}" for k in (*low_dim, *rgb_keys))):
                check_shape_consistency(shapes, key, grp[key].shape[1:], path, demo)
            for key in (schema.KEY_ACTIONS, *(f"{schema.KEY_OBS}/{k}" for k in low_dim)):
                check_finite(grp[key][()], path, demo, key)  # images are uint8 (checked above)
    return meta
