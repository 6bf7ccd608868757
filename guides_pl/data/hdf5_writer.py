"""Write demonstrations in robomimic's HDF5 layout, atomically.

Everything goes to a hidden temporary file next to the target; `close()` after a successful run
writes the `data` attributes and `mask/` filter keys, then renames it into place
(`guides_pl.atomic.replace_synced`: fsync, `os.replace`, fsync of the folder). Leaving the
`with` block by an exception (Ctrl-C included) deletes the temporary file; a killed process
leaves at most a `.<name>.partial-<host>-<pid>.tmp` file, never a half-written dataset under the
target name, and the next writer of the same target removes it (`guides_pl.atomic`).

Layout (see docs/architecture.md, "HDF5"):
```
data                attrs: total, env_args (JSON), task_description, [collector, date, ...]
data/demo_i         attrs: num_samples, model_file, [seed]
  actions (N, A)  states (N, S)  rewards (N,)  dones (N,)
  obs/<key> (N, ...)  next_obs/<key> (N, ...)   images (N, H, W, 3) uint8
  [expert_phase (N,) str]
mask/train, mask/valid   demo names (bytes)
```
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np

from guides_pl.atomic import remove_stale_temps, replace_synced, temp_path
from guides_pl.data import schema

_STR = h5py.string_dtype(encoding="utf-8")


def split_train_valid(names: Sequence[str], valid_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Seeded split of demo names; at least one valid demo once there are two demos and
    `valid_fraction > 0` (robomimic's `split_train_val.py` uses a seeded permutation too)."""
    if not 0.0 <= valid_fraction < 1.0:
        raise ValueError(f"valid_fraction must be in [0, 1), got {valid_fraction}")
    n = len(names)
    n_valid = int(round(n * valid_fraction))
    if valid_fraction > 0 and n >= 2:
        n_valid = max(1, n_valid)
    n_valid = min(n_valid, n - 1) if n else 0
    order = np.random.default_rng(seed).permutation(n)
    valid = sorted((names[i] for i in order[:n_valid]), key=schema.demo_sort_key)
    train = sorted((names[i] for i in order[n_valid:]), key=schema.demo_sort_key)
    return train, valid


class RobomimicWriter:
    """Append demos one at a time; the file appears under `path` only on a clean `close()`.

    Args:
        path: the dataset to create (an existing file is replaced at the end, not before).
        env_args: robomimic's env dict (stored as JSON in `data.attrs["env_args"]`).
        task_description: the task string T_str (`data.attrs["task_description"]`).
        attrs: extra `data` attributes (e.g. collector name).
    """

    def __init__(self, path: str | Path, env_args: Mapping[str, Any], task_description: str,
                 attrs: Mapping[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(self.path, "partial")  # left by a killed earlier writer
        self.tmp_path = temp_path(self.path, "partial")
        self._env_args = dict(env_args)
        self._task = task_description
        self._attrs = dict(attrs or {})
        self._file: h5py.File | None = h5py.File(self.tmp_path, "w")
        self._data = self._file.create_group(schema.DATA_GROUP)
        self.demos: list[str] = []
        self.total = 0

    def add_demo(self, actions: np.ndarray, obs: Mapping[str, np.ndarray], next_obs: Mapping[str, np.ndarray],
                 states: np.ndarray, rewards: np.ndarray, dones: np.ndarray, model_file: str = "",
                 extra: Mapping[str, np.ndarray | Sequence[str]] | None = None,
                 attrs: Mapping[str, Any] | None = None,
                 group_attrs: Mapping[str, Mapping[str, Any]] | None = None) -> str:
        """Write one demo of N steps; returns its name (demo_0, demo_1, ...).

        Args:
            actions: (N, A). states: (N, S). rewards, dones: (N,).
            obs, next_obs: {key: (N, ...)}; images (N, H, W, 3) uint8.
            extra: more per-step datasets under the demo, e.g. {"expert_phase": [str] * N}; a key
                with a "/" lands in a sub-group (e.g. "instructions/condition").
            group_attrs: attributes of those sub-groups, e.g. {"instructions": {"labeler": "kinematic"}}.
        """
        if self._file is None:
            raise RuntimeError(f"{self.path}: writer is closed")
        actions = np.asarray(actions)
        n = actions.shape[0]
        name = schema.demo_name(len(self.demos))
        if n == 0:
            raise ValueError(f"{self.path}: {name} has no steps")
        per_step: dict[str, np.ndarray] = {
            schema.KEY_ACTIONS: actions,
            schema.KEY_STATES: np.asarray(states),
            schema.KEY_REWARDS: np.asarray(rewards),
            schema.KEY_DONES: np.asarray(dones),
        }
        for group_name, group in ((schema.KEY_OBS, obs), (schema.KEY_NEXT_OBS, next_obs)):
            for key, value in group.items():
                per_step[f"{group_name}/{key}"] = np.asarray(value)
        for key, arr in per_step.items():
            if arr.shape[:1] != (n,):
                raise ValueError(f"{self.path}: {name}/{key} has shape {arr.shape}, expected {n} steps")
            if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
                raise ValueError(f"{self.path}: {name}/{key} contains NaN or Inf")
        subgroups = {k.rsplit("/", 1)[0] for k in (extra or {}) if "/" in k}
        unknown = sorted(set(group_attrs or {}) - subgroups)
        if unknown:  # checked before anything of the demo is written
            raise ValueError(f"{self.path}: {name}: group_attrs for {unknown}, which no `extra` key creates")
        grp = self._data.create_group(name)
        for key, arr in per_step.items():
            grp.create_dataset(key, data=arr)
        for key, value in (extra or {}).items():
            arr = np.asarray(value)
            if arr.shape[:1] != (n,):
                raise ValueError(f"{self.path}: {name}/{key} has shape {arr.shape}, expected {n} steps")
            if arr.dtype.kind in "US":
                grp.create_dataset(key, data=[str(v) for v in arr], dtype=_STR)
            else:
                grp.create_dataset(key, data=arr)
        grp.attrs[schema.ATTR_NUM_SAMPLES] = n
        grp.attrs[schema.ATTR_MODEL_FILE] = model_file
        for key, value in (attrs or {}).items():
            grp.attrs[key] = value
        for sub, sub_attrs in (group_attrs or {}).items():
            for key, value in sub_attrs.items():
                grp[sub].attrs[key] = value
        self.demos.append(name)
        self.total += n
        return name

    def close(self, valid_fraction: float = 0.1, split_seed: int = 0,
              split: tuple[Sequence[str], Sequence[str]] | None = None) -> Path:
        """Write `data` attrs and `mask/{train,valid}` (a seeded split, or `split` = (train, valid)
        demo names as given, e.g. those of a converted file), then move the file into place."""
        if self._file is None:
            raise RuntimeError(f"{self.path}: writer is closed")
        attrs = self._data.attrs
        attrs[schema.ATTR_TOTAL] = self.total
        attrs[schema.ATTR_ENV_ARGS] = json.dumps(self._env_args, indent=4)
        attrs[schema.ATTR_TASK_DESCRIPTION] = self._task
        attrs["date"] = time.strftime("%m-%d-%Y")
        for key, value in self._attrs.items():
            attrs[key] = value
        if split is not None:
            unknown = sorted((set(split[0]) | set(split[1])) - set(self.demos))
            if unknown:
                raise ValueError(f"{self.path}: split names demos {unknown} that were not written")
            train, valid = list(split[0]), list(split[1])
        else:
            train, valid = split_train_valid(self.demos, valid_fraction, split_seed)
        mask = self._file.create_group(schema.MASK_GROUP)
        mask.create_dataset(schema.MASK_TRAIN, data=np.array(train, dtype="S"))
        mask.create_dataset(schema.MASK_VALID, data=np.array(valid, dtype="S"))
        self._file.close()
        self._file = None
        replace_synced(self.tmp_path, self.path)
        return self.path

    def abort(self) -> None:
        """Drop everything written so far (the target path is left untouched)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        self.tmp_path.unlink(missing_ok=True)

    def __enter__(self) -> RobomimicWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None or self._file is not None:
            # an exception, or a block that never called close(): nothing is published
            self.abort()
