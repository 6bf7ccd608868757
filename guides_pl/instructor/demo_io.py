"""Reading demos for labeling and writing per-step labels back, atomically.

Labels live at `data/demo_i/instructions/{condition, next_action, parsed}` (names in
`guides_pl.data.schema`). Writes go to a copy of the file that replaces the original only once
every label is in place, so an interrupted run never leaves a half-written HDF5.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from guides_pl.atomic import atomic_edit
from guides_pl.data import schema
from guides_pl.instructor.motion import MotionDeltas, motion_deltas
from guides_pl.instructor.parser import ParsedInstruction

REQUIRED_KEYS = (schema.EEF_POS, schema.EEF_QUAT, schema.GRIPPER_QPOS)


@dataclass
class DemoSteps:
    """One demo's per-step inputs for a labeler.

    Attributes:
        obs: low-dim obs {key: (N, D)} (at least the EEF keys).
        next_obs: the same keys from `next_obs`, or empty when the file has none.
        images: (N, H, W, 3) uint8 from `image_key`, or None.
    """

    name: str
    env_name: str
    task: str
    obs: dict[str, np.ndarray]
    next_obs: dict[str, np.ndarray] = field(default_factory=dict)
    images: np.ndarray | None = None
    actions: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.obs[schema.EEF_POS].shape[0])

    def motion(self) -> MotionDeltas:
        """δM^t for every step (uses next_obs for the last step when present)."""
        nxt = self.next_obs
        has_next = all(k in nxt for k in REQUIRED_KEYS)
        return motion_deltas(
            self.obs[schema.EEF_POS],
            self.obs[schema.EEF_QUAT],
            self.obs[schema.GRIPPER_QPOS],
            nxt.get(schema.EEF_POS) if has_next else None,
            nxt.get(schema.EEF_QUAT) if has_next else None,
            nxt.get(schema.GRIPPER_QPOS) if has_next else None,
        )

    def state(self, t: int) -> dict[str, np.ndarray]:
        """Robot/object state at step t, {key: (D,)}."""
        return {k: v[t] for k, v in self.obs.items()}


def demo_names(f: h5py.File) -> list[str]:
    """`demo_i` names in numeric order."""
    names = [k for k in f[schema.DATA_GROUP].keys() if k.startswith(schema.DEMO_PREFIX)]
    return sorted(names, key=lambda s: int(s[len(schema.DEMO_PREFIX) :]) if s[len(schema.DEMO_PREFIX) :].isdigit() else 1 << 30)


def env_name_and_task(f: h5py.File) -> tuple[str, str]:
    attrs = f[schema.DATA_GROUP].attrs
    env_name = ""
    if schema.ATTR_ENV_ARGS in attrs:
        try:
            env_name = str(json.loads(attrs[schema.ATTR_ENV_ARGS]).get("env_name", ""))
        except (TypeError, ValueError):
            env_name = ""
    task = attrs.get(schema.ATTR_TASK_DESCRIPTION, "")
    task = task.decode() if isinstance(task, bytes) else str(task)
    return env_name, task or f"Complete the {env_name or 'manipulation'} task."


def check_keys(path: str | Path, f: h5py.File, names: Sequence[str]) -> None:
    """Raise a ValueError naming the file, demo and missing EEF keys."""
    if schema.DATA_GROUP not in f:
        raise ValueError(f"{path}: no '{schema.DATA_GROUP}' group; not a robomimic HDF5")
    for name in names:
        obs = f[schema.DATA_GROUP][name].get(schema.KEY_OBS)
        have = set(obs.keys()) if obs is not None else set()
        missing = [k for k in REQUIRED_KEYS if k not in have]
        if missing:
            raise ValueError(
                f"{path}: data/{name}/obs is missing {missing} (needed for motion deltas; has {sorted(have)})"
            )


def read_demo(f: h5py.File, name: str, image_key: str | None = None, env_name: str = "", task: str = "") -> DemoSteps:
    """Load what the labelers need from `data/<name>`."""
    g = f[schema.DATA_GROUP][name]
    low = [*REQUIRED_KEYS, schema.OBJECT]
    obs = {k: np.asarray(g[schema.KEY_OBS][k]) for k in low if k in g[schema.KEY_OBS]}
    nxt = {}
    if schema.KEY_NEXT_OBS in g:
        nxt = {k: np.asarray(g[schema.KEY_NEXT_OBS][k]) for k in low if k in g[schema.KEY_NEXT_OBS]}
    images = None
    if image_key is not None:
        if image_key not in g[schema.KEY_OBS]:
            raise ValueError(f"{f.filename}: data/{name}/obs has no image key {image_key!r}")
        images = np.asarray(g[schema.KEY_OBS][image_key])
    actions = np.asarray(g[schema.KEY_ACTIONS]) if schema.KEY_ACTIONS in g else None
    return DemoSteps(name, env_name, task, obs, nxt, images, actions)


def iter_demos(
    path: str | Path, image_key: str | None = None, demos: Sequence[str] | None = None
) -> Iterator[DemoSteps]:
    """Validated demos of an HDF5, one at a time."""
    with h5py.File(path, "r") as f:
        names = list(demos) if demos is not None else demo_names(f)
        check_keys(path, f, names)
        env_name, task = env_name_and_task(f)
        for name in names:
            yield read_demo(f, name, image_key, env_name, task)


def existing_labeler(f: h5py.File, name: str) -> str | None:
    g = f[schema.DATA_GROUP][name]
    if schema.INSTRUCTIONS_GROUP not in g:
        return None
    v = g[schema.INSTRUCTIONS_GROUP].attrs.get(schema.ATTR_LABELER)
    return v.decode() if isinstance(v, bytes) else (None if v is None else str(v))


def write_labels_atomic(
    path: str | Path, labels: Mapping[str, Sequence[ParsedInstruction]], labeler: str
) -> None:
    """Write `labels` {demo: [per-step instruction]} into `path`, replacing earlier labels.

    The file is copied next to itself, written, flushed and renamed over the original. Unparsed
    steps are stored as empty strings with `parsed = False`, never as real labels.
    """
    path = Path(path)
    str_dt = h5py.string_dtype(encoding="utf-8")
    with atomic_edit(path, "labels") as tmp, h5py.File(tmp, "r+") as f:
        for name, steps in labels.items():
            g = f[schema.DATA_GROUP][name]
            n = int(g[schema.KEY_OBS][schema.EEF_POS].shape[0])
            if len(steps) != n:
                raise ValueError(f"{path}: {len(steps)} labels for data/{name} with {n} steps")
            if schema.INSTRUCTIONS_GROUP in g:
                del g[schema.INSTRUCTIONS_GROUP]  # replace, never append
            ig = g.create_group(schema.INSTRUCTIONS_GROUP)
            ig.create_dataset(schema.KEY_CONDITION, data=[s.condition if s.parsed else "" for s in steps], dtype=str_dt)
            ig.create_dataset(schema.KEY_NEXT_ACTION, data=[s.next_action if s.parsed else "" for s in steps], dtype=str_dt)
            ig.create_dataset(schema.KEY_PARSED, data=np.array([s.parsed for s in steps], dtype=bool))
            ig.attrs[schema.ATTR_LABELER] = labeler
        f.flush()


def read_labels(path: str | Path, name: str) -> tuple[list[str], list[str], np.ndarray] | None:
    """(conditions, next_actions, parsed (N,) bool) of a demo, or None when it has no labels."""
    with h5py.File(path, "r") as f:
        g = f[schema.DATA_GROUP][name]
        if schema.INSTRUCTIONS_GROUP not in g:
            return None
        ig = g[schema.INSTRUCTIONS_GROUP]
        cond = [s.decode() if isinstance(s, bytes) else str(s) for s in ig[schema.KEY_CONDITION][()]]
        act = [s.decode() if isinstance(s, bytes) else str(s) for s in ig[schema.KEY_NEXT_ACTION][()]]
        return cond, act, np.asarray(ig[schema.KEY_PARSED][()], dtype=bool)
