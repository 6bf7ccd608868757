"""`guides-pl convert`: robomimic HDF5 ↔ LeRobot v3 dataset folder.

    guides-pl convert --src data/lift.hdf5 --dst data/lift_lerobot           # HDF5 → LeRobot
    guides-pl convert --src data/lift_lerobot --dst data/lift_again.hdf5     # LeRobot → HDF5

Names (the direction is told by the source: a folder is LeRobot, a file HDF5):

| robomimic HDF5 | LeRobot feature |
|---|---|
| `obs/<camera>_image` (N, H, W, 3) uint8 | `observation.images.<camera>` (video) |
| `obs/<key>` | `observation.<key>` (dtype kept) |
| `actions` / `states` / `rewards` / `dones` | `action` / `sim_state` / `next.reward` / `next.done` |
| `data` attrs env_args, task_description; `model_file`; `mask/` | `meta/guides_pl.json`; the task string |

A LeRobot dataset from elsewhere maps the same way (`observation.state` → obs `state`; other dots
become `_`); missing `sim_state` / `next.*` become zero states, zero rewards and a done last step,
and its split is a seeded 10% valid one. `next_obs` is rebuilt as the next step's obs (the last
step repeats its own). Per-step labels (`instructions/`) do not travel (LeRobot has no per-frame
strings): label the converted file again.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.data import schema
from guides_pl.data.hdf5_writer import RobomimicWriter
from guides_pl.data.lerobot_format import BOOKKEEPING, read_episodes, read_info
from guides_pl.data.lerobot_writer import SIDE_FILE, EpisodeData, VideoOptions, write_lerobot
from guides_pl.data.validate import DatasetError, open_readonly, read_file_meta

IMAGES = "observation.images."
OBS = "observation."
ACTION, SIM_STATE, REWARD, DONE = "action", "sim_state", "next.reward", "next.done"
DEFAULT_FPS = 20  # robosuite's control_freq default


def obs_to_feature(key: str) -> str:
    if key.endswith(schema.IMAGE_SUFFIX):
        return IMAGES + key[: -len(schema.IMAGE_SUFFIX)]
    return OBS + key


def feature_to_obs(name: str) -> str | None:
    """The HDF5 obs key of a LeRobot feature (None: not an observation)."""
    if name.startswith(IMAGES):
        return name[len(IMAGES):].replace(".", "_") + schema.IMAGE_SUFFIX
    if name == "observation.image":
        return "image"
    if name.startswith(OBS):
        return name[len(OBS):].replace(".", "_")
    return None


def hdf5_to_lerobot(src: str | Path, dst: str | Path, fps: int | None = None, video: VideoOptions | None = None,
                    overwrite: bool = False) -> Path:
    """Write the robomimic file `src` as a LeRobot v3 dataset folder `dst`."""
    src = Path(src)
    with open_readonly(src) as f:
        meta = read_file_meta(f, src)
        data = f[schema.DATA_GROUP]
        env_kwargs = meta.env_args.get(schema.ENV_KWARGS) or {}
        fps = int(fps or env_kwargs.get("control_freq") or DEFAULT_FPS)
        episodes, video_keys = [], []
        for name in meta.demos:
            demo = data[name]
            feats: dict[str, np.ndarray] = {}
            for key in demo[schema.KEY_OBS]:
                arr = demo[schema.KEY_OBS][key][()]
                feats[obs_to_feature(key)] = arr
                if key.endswith(schema.IMAGE_SUFFIX) and obs_to_feature(key) not in video_keys:
                    video_keys.append(obs_to_feature(key))
            for key, feature in ((schema.KEY_ACTIONS, ACTION), (schema.KEY_STATES, SIM_STATE),
                                 (schema.KEY_REWARDS, REWARD), (schema.KEY_DONES, DONE)):
                if key not in demo:
                    raise DatasetError(f"missing {key!r}", file=src, demo=name, key=key)
                feats[feature] = demo[key][()]
            attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in demo.attrs.items()
                     if k not in (schema.ATTR_MODEL_FILE, schema.ATTR_NUM_SAMPLES)}
            model_file = demo.attrs.get(schema.ATTR_MODEL_FILE, "")
            episodes.append(EpisodeData(feats, meta.task_description, extra={
                "name": name, "model_file": model_file.decode() if isinstance(model_file, bytes) else str(model_file),
                "attrs": _plain(attrs)}))
        data_attrs = {k: _plain(v.item() if hasattr(v, "item") else v) for k, v in data.attrs.items()
                      if k not in (schema.ATTR_TOTAL, schema.ATTR_ENV_ARGS, schema.ATTR_TASK_DESCRIPTION)}
    side = {"format": "guides-pl robomimic side data", "env_args": meta.env_args,
            "task_description": meta.task_description, "masks": meta.masks, "data_attrs": data_attrs}
    return write_lerobot(dst, episodes, fps, video_keys, robot_type=env_kwargs.get("robots") and str(env_kwargs["robots"]),
                         side=side, video=video, overwrite=overwrite)


def _plain(x: Any) -> Any:
    if isinstance(x, bytes):
        return x.decode()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    return x


def _side(root: Path) -> dict[str, Any]:
    path = root / SIDE_FILE
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"not JSON ({err})", file=path) from err
    return doc if isinstance(doc, dict) else {}


def lerobot_to_hdf5(src: str | Path, dst: str | Path, valid_fraction: float = 0.1, split_seed: int = 0) -> Path:
    """Write the LeRobot v3 dataset folder `src` as a robomimic HDF5 file `dst` (atomically)."""
    src = Path(src)
    info = read_info(src)
    side = _side(src)
    extras = side.get("episodes") or []
    if ACTION not in info["features"]:
        raise DatasetError(f"field 'features' has no {ACTION!r} (a policy learns from it)", file=src / "meta/info.json")
    obs_names = {n: feature_to_obs(n) for n in info["features"] if n not in BOOKKEEPING and feature_to_obs(n)}
    env_args = side.get("env_args") or {schema.ENV_NAME: info.get("robot_type") or "lerobot", schema.ENV_TYPE: 1,
                                        schema.ENV_KWARGS: {}}
    task = side.get("task_description")
    names: list[str] = []
    writer: RobomimicWriter | None = None
    try:
        for i, ep in enumerate(read_episodes(src)):
            fr = ep.frames
            n = ep.length
            obs = {key: fr[name] for name, key in obs_names.items()}
            next_obs = {k: np.concatenate([v[1:], v[-1:]]) for k, v in obs.items()}
            dones = fr.get(DONE)
            if dones is None:
                dones = np.zeros(n, dtype=np.int64)
                dones[-1] = 1
            extra = extras[i] if i < len(extras) and isinstance(extras[i], dict) else {}
            if writer is None:
                attrs = {k: v for k, v in (side.get("data_attrs") or {}).items() if k != "date"}
                writer = RobomimicWriter(dst, env_args, task or ep.task, attrs={**attrs, "converted_from": str(src)})
            name = writer.add_demo(fr[ACTION], obs, next_obs, fr.get(SIM_STATE, np.zeros((n, 0))),
                                   fr.get(REWARD, np.zeros(n)), dones, model_file=str(extra.get("model_file", "")),
                                   attrs=extra.get("attrs") or {})
            names.append(str(extra.get("name", name)))
        if writer is None:
            raise DatasetError("holds no episodes", file=src)
        masks = side.get("masks") or {}
        split = None
        if masks.get(schema.MASK_TRAIN) is not None and names == writer.demos:  # the source file's own split
            split = (list(masks[schema.MASK_TRAIN]), list(masks.get(schema.MASK_VALID) or []))
        return writer.close(valid_fraction, split_seed, split=split)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="guides-pl convert", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--src", type=Path, required=True, help="a robomimic .hdf5 file or a LeRobot v3 dataset folder")
    p.add_argument("--dst", type=Path, required=True, help="the folder (from HDF5) or .hdf5 file (from LeRobot) to write")
    p.add_argument("--fps", type=int, help="HDF5 → LeRobot: frames per second (default: env_kwargs.control_freq, 20)")
    p.add_argument("--vcodec", default=VideoOptions.vcodec, help="HDF5 → LeRobot: video codec (LeRobot's libsvtav1)")
    p.add_argument("--pix-fmt", default=VideoOptions.pix_fmt)
    p.add_argument("--crf", type=int, default=VideoOptions.crf, help="0 with libx264 + yuv444p: nearly lossless")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --dst folder")
    p.add_argument("--valid-fraction", type=float, default=0.1, help="LeRobot → HDF5 without a stored split")
    p.add_argument("--split-seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.src.is_dir():
        out = lerobot_to_hdf5(args.src, args.dst, args.valid_fraction, args.split_seed)
    else:
        out = hdf5_to_lerobot(args.src, args.dst, args.fps, VideoOptions(args.vcodec, args.pix_fmt, args.crf),
                              overwrite=args.overwrite)
    print(f"{args.src} -> {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
