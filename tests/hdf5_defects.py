"""A catalogue of defects for robomimic HDF5 files, each with the verdict a validator must reach.

`write_valid` writes a small file in robomimic's layout; a defect `(name, i, c)` changes it
(`i` picks the demo, `c` the variant) and returns its verdict: None (does not apply to this file),
`OK` (benign: the file must still be accepted) or `(demo | None, text)` (harmful: the error must
name that demo and the key `text`). Used by tests/test_data_validate_fuzz.py.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from hypothesis import strategies as st

from guides_pl.data.schema import DEFAULT_LOW_DIM_KEYS

IMAGE = "agentview_image"
ODD_NAMES = ["demo_10", "demo_007", "demo_\u00b2", "demo_\u0663", "traj", "demo-1", "demo_ 1", "Demo_1", "demo_1.5",
             "demo_"]


@dataclass(frozen=True)
class Spec:
    """The valid file a defect list starts from."""

    lengths: tuple[int, ...]
    object_dim: int
    dtype: str
    image: bool
    masks: bool
    next_obs: bool
    description: bool
    instructions: bool


specs = st.builds(
    Spec,
    lengths=st.lists(st.integers(1, 5), min_size=1, max_size=3).map(tuple),
    object_dim=st.integers(1, 6),
    dtype=st.sampled_from(["float32", "float64"]),
    image=st.booleans(),
    masks=st.booleans(),
    next_obs=st.booleans(),
    description=st.booleans(),
    instructions=st.booleans(),
)


def write_valid(path: Path, spec: Spec, seed: int) -> None:
    """A file in the layout robomimic's dataset_states_to_obs.py + split_train_val.py write."""
    rng = np.random.default_rng(seed)
    dims = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": spec.object_dim}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for i, n in enumerate(spec.lengths):
            g = data.create_group(f"demo_{i}")
            g["actions"] = rng.uniform(-1, 1, (n, 7)).astype(spec.dtype)
            g["states"] = rng.normal(size=(n, 5))
            g["rewards"] = np.zeros(n)
            g["dones"] = np.r_[np.zeros(n - 1, dtype=np.int64), 1]
            for k, d in dims.items():
                x = rng.normal(size=(n + 1, d)).astype(spec.dtype)
                g[f"obs/{k}"] = x[:-1]
                if spec.next_obs:
                    g[f"next_obs/{k}"] = x[1:]
            if spec.image:
                g[f"obs/{IMAGE}"] = rng.integers(0, 256, (n, 4, 4, 3), dtype=np.uint8)
            if spec.instructions:  # per-step labels as `guides-pl label` writes them
                g["instructions/condition"] = np.array([b"the gripper is open"] * n)
                g["instructions/next_action"] = np.array([b"move to the cube"] * n)
            g.attrs["num_samples"] = n
            g.attrs["model_file"] = "<mujoco/>"
        data.attrs["total"] = sum(spec.lengths)
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {}})
        if spec.description:
            data.attrs["task_description"] = "lift the cube"
        if spec.masks:
            names = [f"demo_{i}" for i in range(len(spec.lengths))]
            f["mask/valid"] = np.array(names[:1], dtype="S")
            f["mask/train"] = np.array(names[1:], dtype="S")


OK = "ok"
Verdict = str | tuple[str | None, str] | None
Defect = Callable[[h5py.File, int, int], Verdict]


def demos(f: h5py.File) -> list[str]:
    data = f.get("data")
    if not isinstance(data, h5py.Group):
        return []
    return sorted(k for k in data if isinstance(data.get(k), h5py.Group))


def replace(g: h5py.Group, key: str, value: object = None) -> None:
    """Put `value` at `g[key]` (a new empty group when `value` is None)."""
    del g[key]
    if value is None:
        g.create_group(key)
    else:
        g[key] = value


def on_demo(fn: Callable[[h5py.Group, str, int], Verdict]) -> Defect:
    """A defect of demo number `i` (mod the demo count): `fn(demo_group, demo_name, c)`."""

    def apply(f: h5py.File, i: int, c: int) -> Verdict:
        names = demos(f)
        return fn(f["data"][names[i % len(names)]], names[i % len(names)], c) if names else None

    return apply


def on_dataset(fn: Callable[[h5py.Group, str, np.ndarray, int], None], keys: tuple[str, ...]) -> Defect:
    """A harmful defect of dataset `keys[c]` of a demo: `fn(parent, leaf name, data, c)`."""

    def apply(g: h5py.Group, name: str, c: int) -> Verdict:
        key = keys[c % len(keys)]
        if not isinstance(g.get(key), h5py.Dataset) or g[key].ndim != (4 if key in IMAGES else 2):
            return None  # only datasets still shaped as written: defects do not stack on one key
        parent, leaf = (g["obs"], key[4:]) if key.startswith("obs/") else (g, key)
        fn(parent, leaf, parent[leaf][()], c)
        return (name, key)

    return on_demo(apply)


LOW_DIM = ("actions", *(f"obs/{k}" for k in DEFAULT_LOW_DIM_KEYS))
IMAGES = (f"obs/{IMAGE}",)


def _nonfinite(g: h5py.Group, leaf: str, x: np.ndarray, c: int) -> None:
    if x.dtype.kind == "f" and x.size:
        x.reshape(-1)[(c * 7) % x.size] = [np.nan, np.inf, -np.inf][c % 3]
    else:  # recast to int/bool by phase 0 or emptied: a float array again, with NaN in it
        x = np.full(x.shape if x.size else (1, *x.shape[1:]), np.nan)
    replace(g, leaf, x)


def _wrong_length(g: h5py.Group, leaf: str, x: np.ndarray, c: int) -> None:
    replace(g, leaf, [x[:-1], np.concatenate([x, x]), np.float64(1.0), h5py.Empty("f8")][c % 4])


def _not_numeric(g: h5py.Group, leaf: str, x: np.ndarray, c: int) -> None:
    replace(g, leaf, x.astype(np.complex64) if c % 2 else np.full(x.shape, b"x"))


def _image_layout(g: h5py.Group, leaf: str, x: np.ndarray, c: int) -> None:
    replace(g, leaf, [x.astype(np.float32), x.astype(np.uint16), x.astype(np.int8), x.transpose(0, 3, 1, 2),
                      x[..., 0], np.concatenate([x, x[..., :1]], -1)][c % 6])


def _actions_not_2d(g: h5py.Group, leaf: str, x: np.ndarray, c: int) -> None:
    replace(g, leaf, h5py.Empty("f8") if c % 2 else x.reshape(-1))


def _group_instead(g: h5py.Group, leaf: str, x: np.ndarray, c: int) -> None:
    replace(g, leaf)


def _delete(g: h5py.Group, leaf: str, x: np.ndarray, c: int) -> None:
    del g[leaf]


def _dim_differs(f: h5py.File, i: int, c: int) -> Verdict:
    key = ("actions", "obs/object", f"obs/{IMAGE}")[c % 3]
    names = demos(f)
    g = f["data"][names[i % len(names)]] if len(names) > 1 else None
    if g is None or not isinstance(g.get(key), h5py.Dataset) or g[key].ndim < 2:
        return None
    x = g[key][()]
    replace(g, key, np.concatenate([x, x[:, :1]], axis=1))
    return (None, key)  # whichever demo comes second in robomimic's order is named


def _zero_length(g: h5py.Group, name: str, c: int) -> Verdict:
    keys: list[str] = []
    g.visititems(lambda key, obj: keys.append(key) if isinstance(obj, h5py.Dataset) and obj.ndim else None)
    for key in keys:
        replace(g, key, g[key][:0])
    g.attrs["num_samples"] = 0
    return (name, "actions")


def _bad_num_samples(g: h5py.Group, name: str, c: int) -> Verdict:
    n = g["actions"].shape[0] if isinstance(g.get("actions"), h5py.Dataset) and g["actions"].ndim else 1
    g.attrs["num_samples"] = ["abc", np.array([1, 2]), np.nan, n + 0.5, n + 3][c % 5]
    return (name, "num_samples" if c % 5 < 4 else "actions")


def _missing_group(key: str) -> Callable[[h5py.Group, str, int], Verdict]:
    def apply(g: h5py.Group, name: str, c: int) -> Verdict:
        if key not in g:
            return None
        if c % 2:
            replace(g, key, np.zeros(3))
        else:
            del g[key]
        return (name, key)

    return apply


def _bad_instructions(g: h5py.Group, name: str, c: int) -> Verdict:
    labels = g.get("instructions")
    if not isinstance(labels, h5py.Group) or not {"condition", "next_action"} <= set(labels):
        return None
    if c % 4 < 2:
        _missing_group("instructions")(g, name, c)
        return (name, "instructions")
    key = ("condition", "next_action")[c % 2]
    replace(labels, key, labels[key][1:] if c % 4 == 2 else None)
    return (name, f"instructions/{key}")


def _rename(update_masks: bool) -> Defect:
    """Give a demo an odd name (robomimic sorts by the number after `demo_`; others sort last)."""

    def apply(f: h5py.File, i: int, c: int) -> Verdict:
        names, new = demos(f), ODD_NAMES[c % len(ODD_NAMES)]
        if not names or new in f["data"]:
            return None
        old = names[i % len(names)]
        f["data"].move(old, new)
        masks = f.get("mask")
        if not isinstance(masks, h5py.Group):
            return OK
        listed = {k: [x.decode() for x in masks[k][()]] for k in masks}
        if not update_masks:
            return (None, "mask/") if any(old in v for v in listed.values()) else OK
        for k, v in listed.items():
            replace(masks, k, np.array([(new if x == old else x).encode() for x in v], dtype="S"))
        return OK

    return apply


def _drop_masks(f: h5py.File, i: int, c: int) -> Verdict:
    if "mask" in f:
        del f["mask"]
    return OK


def _drop_optional(g: h5py.Group, name: str, c: int) -> Verdict:
    key = ("next_obs", "states", "rewards", "dones")[c % 4]
    if key in g:
        del g[key]
    if c % 3 == 0 and "num_samples" in g.attrs:
        del g.attrs["num_samples"]
    return OK


def _recast(g: h5py.Group, name: str, c: int) -> Verdict:
    """Legal dtype/storage changes of a low-dim key: ints, bools, float16, gzip chunks."""
    key = f"obs/{DEFAULT_LOW_DIM_KEYS[c % len(DEFAULT_LOW_DIM_KEYS)]}"
    if not isinstance(g.get(key), h5py.Dataset):
        return None
    x = g[key][()]
    del g[key]
    if c % 4 == 3:
        g.create_dataset(key, data=x, compression="gzip", chunks=True)
    else:
        g[key] = x.astype(("int32", "bool", "float16")[c % 4])
    return OK


def _extra_attrs(f: h5py.File, i: int, c: int) -> Verdict:
    values = ["text", 3, 2.5, np.arange(4), np.bytes_(b"\xff\xfe"), json.dumps({"a": 1}), np.array([b"x", b"y"])]
    targets = [f, f.get("data"), *(f["data"][d] for d in demos(f))]
    target = targets[i % len(targets)]
    if target is None:
        return None
    target.attrs[f"x_{c}"] = values[c % len(values)]
    obs = target.get("obs") if isinstance(target, h5py.Group) else None
    if isinstance(obs, h5py.Group):
        for ds in obs.values():
            ds.attrs["x_unit"] = "m"
    return OK


def _extra_env_field(f: h5py.File, i: int, c: int) -> Verdict:
    data = f.get("data")
    try:
        args = json.loads(data.attrs["env_args"])
    except (AttributeError, KeyError, TypeError, ValueError):
        return None
    if not isinstance(args, dict) or not isinstance(args.get("env_name"), str):
        return None
    args.update(env_version="1.4.1", extra={"nested": [1, None]})
    data.attrs["env_args"] = json.dumps(args, indent=4)
    return OK


def _extra_obs_key(g: h5py.Group, name: str, c: int) -> Verdict:
    """An observation key nobody asked for: its shape and dtype do not matter."""
    if not isinstance(g.get("obs"), h5py.Group) or f"extra_{c}" in g["obs"]:
        return None
    g["obs"][f"extra_{c}"] = [np.zeros((2, 3)), np.array([b"a", b"b"]), np.full(3, np.nan), np.int8(1)][c % 4]
    return OK


def _extra_non_demo(f: h5py.File, i: int, c: int) -> Verdict:
    data = f.get("data")
    if not isinstance(data, h5py.Group) or {"meta", "notes"} & set(data):
        return None
    if c % 2:  # a group under data/ is a demo to robomimic: it must look like one
        data.create_group("meta")
        return ("meta", "actions")
    data["notes"] = np.array([b"collected by hand"])
    f.require_group("extra").attrs["x"] = 1
    return OK


def _env_args(f: h5py.File, i: int, c: int) -> Verdict:
    data = f.get("data")
    if not isinstance(data, h5py.Group) or "env_args" not in data.attrs:
        return None
    if c % 7 == 6:
        del data.attrs["env_args"]
    else:
        data.attrs["env_args"] = ["{not json", json.dumps([1, 2]), json.dumps({"type": 1}), 5,
                                  np.bytes_(b'{"env_name": "\xff"}'), json.dumps({"env_name": 3})][c % 7]
    return (None, "env_args")


def _description(f: h5py.File, i: int, c: int) -> Verdict:
    if not isinstance(f.get("data"), h5py.Group):
        return None
    f["data"].attrs["task_description"] = np.bytes_(b"lift \xff cube")
    return (None, "task_description")


def _bad_mask(f: h5py.File, i: int, c: int) -> Verdict:
    masks = f.get("mask")
    if not isinstance(masks, h5py.Group) or "valid" not in masks:
        return None
    replace(masks, "valid", [np.array([b"demo_99"]), np.array([b"\xff"]), np.array([1, 2]), None][c % 4])
    return (None, "mask/valid")


def _mask_not_group(f: h5py.File, i: int, c: int) -> Verdict:
    if "mask" not in f:
        return None
    replace(f, "mask", np.array([b"demo_0"]))
    return (None, "mask")


def _data_missing(f: h5py.File, i: int, c: int) -> Verdict:
    if "data" not in f:
        return None
    if c % 2:
        replace(f, "data", np.zeros(1))
    else:
        del f["data"]
    return (None, "'data'")


def _no_demos(f: h5py.File, i: int, c: int) -> Verdict:
    if not isinstance(f.get("data"), h5py.Group):
        return None
    for d in demos(f):
        del f["data"][d]
    return (None, "no demos")


def _dangling_link(f: h5py.File, i: int, c: int) -> Verdict:
    if not isinstance(f.get("data"), h5py.Group) or "demo_77" in f["data"]:
        return None
    f["data"]["demo_77"] = h5py.SoftLink("/nowhere")
    return ("demo_77", "link")


# Phase 0 rewrites the layout (names, masks, dtypes) before phase 1 injects content defects, so a
# later benign defect never repairs an earlier harmful one and the expected demo names stay valid.
PHASE0: dict[str, Defect] = {
    "drop_masks": _drop_masks,
    "rename": _rename(update_masks=True),
    "rename_unlisted": _rename(update_masks=False),
    "recast": on_demo(_recast),
    "drop_optional": on_demo(_drop_optional),
}
PHASE1: dict[str, Defect] = {
    "extra_attrs": _extra_attrs,
    "extra_env_field": _extra_env_field,
    "extra_obs_key": on_demo(_extra_obs_key),
    "extra_non_demo": _extra_non_demo,
    "missing_key": on_dataset(_delete, LOW_DIM + IMAGES),
    "key_is_group": on_dataset(_group_instead, LOW_DIM + IMAGES),
    "wrong_length": on_dataset(_wrong_length, LOW_DIM[1:] + IMAGES),
    "not_numeric": on_dataset(_not_numeric, LOW_DIM),
    "nonfinite": on_dataset(_nonfinite, LOW_DIM),
    "image_layout": on_dataset(_image_layout, IMAGES),
    "actions_not_2d": on_dataset(_actions_not_2d, ("actions",)),
    "dim_differs": _dim_differs,
    "zero_length": on_demo(_zero_length),
    "bad_num_samples": on_demo(_bad_num_samples),
    "missing_obs": on_demo(_missing_group("obs")),
    "instructions_bad": on_demo(_bad_instructions),
    "env_args_bad": _env_args,
    "description_bad": _description,
    "mask_bad": _bad_mask,
    "mask_not_group": _mask_not_group,
    "data_missing": _data_missing,
    "no_demos": _no_demos,
    "dangling_link": _dangling_link,
}
DEFECTS = {**PHASE0, **PHASE1}
defects = st.lists(st.tuples(st.sampled_from(sorted(DEFECTS)), st.integers(0, 3), st.integers(0, 13)), max_size=3)



def build(directory: Path, spec: Spec, steps: list[tuple[str, int, int]]) -> tuple[Path, list[tuple[str, Verdict]]]:
    """Write the valid file and apply the defects in phase order; return [(defect, verdict)]."""
    path = directory / f"{uuid.uuid4().hex}.hdf5"
    write_valid(path, spec, seed=len(steps))
    verdicts: list[tuple[str, Verdict]] = []
    ordered = [s for s in steps if s[0] in PHASE0] + [s for s in steps if s[0] in PHASE1]
    with h5py.File(path, "a") as f:
        for name, i, c in ordered:
            verdicts.append((name, DEFECTS[name](f, i, c)))
    return path, verdicts
