"""Write episodes as a LeRobot v3 dataset folder (the layout in :mod:`guides_pl.data.lerobot_format`),
with pyarrow and PyAV, without LeRobot.

One data file, one episodes file and one mp4 per camera (episodes one after another, as LeRobot
packs them); `timestamp = frame_index / fps`. Videos are encoded as LeRobot encodes them by default
(AV1 with libsvtav1, yuv420p, GOP 2, CRF 30: lossy); `vcodec="libx264"` with `crf=0` and `yuv444p`
is nearly lossless. Everything is written into a hidden sibling folder that is renamed into place
when complete, so a reader never sees half a dataset. `meta/guides_pl.json` keeps what a LeRobot
dataset has no field for (env_args, per-episode MJCF, the train/valid split); LeRobot ignores it.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.atomic import temp_path
from guides_pl.data.lerobot_format import INFO, TASKS
from guides_pl.extras import require

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
SIDE_FILE = "meta/guides_pl.json"


@dataclass
class VideoOptions:
    """How camera frames are encoded (LeRobot's defaults)."""

    vcodec: str = "libsvtav1"
    pix_fmt: str = "yuv420p"
    crf: int = 30
    g: int = 2


@dataclass
class EpisodeData:
    """One episode to write: `features[name]` (N, *shape); video features (N, H, W, 3) uint8."""

    features: dict[str, np.ndarray]
    task: str
    extra: dict[str, Any] = field(default_factory=dict)  # per-episode side data (model_file, name)


def _feature_spec(name: str, arr: np.ndarray, video: bool) -> dict[str, Any]:
    if video:
        h, w, c = arr.shape[1:]
        return {"dtype": "video", "shape": [int(h), int(w), int(c)], "names": ["height", "width", "channels"]}
    shape = [int(x) for x in arr.shape[1:]] or [1]
    return {"dtype": str(arr.dtype), "shape": shape, "names": None}


def _arrow_column(arr: np.ndarray) -> Any:
    pa = require("pyarrow")
    if arr.ndim == 1:
        return pa.array(arr)
    if arr.ndim != 2:
        raise ValueError(f"only scalar and vector features go to parquet, got shape {arr.shape[1:]}")
    return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), arr.shape[1])


def _encode(path: Path, frames: np.ndarray, fps: int, opts: VideoOptions) -> None:
    av = require("av")
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(opts.vcodec, rate=fps)
        stream.width, stream.height = int(frames.shape[2]), int(frames.shape[1])
        stream.pix_fmt = opts.pix_fmt
        stream.options = {"crf": str(opts.crf), "g": str(opts.g)}
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _stats(arr: np.ndarray, video: bool) -> dict[str, Any]:
    """LeRobot's per-feature stats (min/max/mean/std/count); images per channel in [0, 1]."""
    x = arr.astype(np.float64)
    if video:
        x = x.reshape(-1, x.shape[-1]) / 255.0
        per = {k: getattr(np, k)(x, axis=0).reshape(-1, 1, 1).tolist() for k in ("min", "max", "mean", "std")}
    else:
        x = x.reshape(len(x), -1)
        per = {k: getattr(np, k)(x, axis=0).tolist() for k in ("min", "max", "mean", "std")}
    return {**per, "count": [int(len(arr))]}


def write_lerobot(root: str | Path, episodes: Sequence[EpisodeData], fps: int, video_keys: Sequence[str] = (),
                  robot_type: str | None = None, side: Mapping[str, Any] | None = None,
                  video: VideoOptions | None = None, overwrite: bool = False) -> Path:
    """Write `episodes` as a LeRobot v3 dataset at `root`; returns `root`.

    Args:
        episodes: all with the same feature names, shapes and dtypes.
        fps: frames per second (timestamps are `frame_index / fps`).
        video_keys: the features stored as mp4 (the rest go to parquet).
        side: extra dataset-level data for `meta/guides_pl.json` (episodes' `extra` join it).
        overwrite: replace an existing `root` (else refused).
    """
    pa = require("pyarrow")
    import pyarrow.parquet as pq

    root, video = Path(root), video or VideoOptions()
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root}: exists; pass overwrite=True (--overwrite) to replace it")
    if not episodes:
        raise ValueError(f"{root}: no episodes to write")
    names = list(episodes[0].features)
    tmp = temp_path(root, "partial")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tasks = list(dict.fromkeys(ep.task for ep in episodes))
        starts = np.cumsum([0] + [len(ep.features[names[0]]) for ep in episodes])
        columns: dict[str, list[np.ndarray]] = {n: [] for n in names if n not in video_keys}
        book: dict[str, list[np.ndarray]] = {k: [] for k in ("timestamp", "frame_index", "episode_index", "index",
                                                             "task_index")}
        rows: list[dict[str, Any]] = []
        for e, ep in enumerate(episodes):
            if list(ep.features) != names:
                raise ValueError(f"{root}: episode {e} has features {list(ep.features)}, episode 0 {names}")
            n = int(starts[e + 1] - starts[e])
            for name in columns:
                columns[name].append(ep.features[name])
            book["timestamp"].append((np.arange(n) / fps).astype(np.float32))
            book["frame_index"].append(np.arange(n, dtype=np.int64))
            book["episode_index"].append(np.full(n, e, dtype=np.int64))
            book["index"].append(np.arange(starts[e], starts[e + 1], dtype=np.int64))
            book["task_index"].append(np.full(n, tasks.index(ep.task), dtype=np.int64))
            row: dict[str, Any] = {"episode_index": e, "tasks": [ep.task], "length": n,
                                   "data/chunk_index": 0, "data/file_index": 0,
                                   "dataset_from_index": int(starts[e]), "dataset_to_index": int(starts[e + 1])}
            for key in video_keys:
                row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                            f"videos/{key}/from_timestamp": float(starts[e] / fps),
                            f"videos/{key}/to_timestamp": float(starts[e + 1] / fps)})
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
            rows.append(row)
        full = {k: np.concatenate(v) for k, v in {**columns, **book}.items()}
        (tmp / "data/chunk-000").mkdir(parents=True)
        pq.write_table(pa.table({k: _arrow_column(v) for k, v in full.items()}),
                       tmp / DATA_PATH.format(chunk_index=0, file_index=0))
        (tmp / EPISODES_PATH).parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(rows), tmp / EPISODES_PATH)
        pq.write_table(pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": tasks}), tmp / TASKS)
        features: dict[str, Any] = {}
        stats: dict[str, Any] = {}
        for name in names:
            arr0 = episodes[0].features[name]
            features[name] = _feature_spec(name, arr0, name in video_keys)
            whole = full[name] if name in full else np.concatenate([ep.features[name] for ep in episodes])
            stats[name] = _stats(whole, name in video_keys)
            if name in video_keys:
                _encode(tmp / VIDEO_PATH.format(video_key=name, chunk_index=0, file_index=0), whole, fps, video)
                features[name]["info"] = {"video.fps": fps, "video.height": int(arr0.shape[1]),
                                          "video.width": int(arr0.shape[2]), "video.channels": int(arr0.shape[3]),
                                          "video.codec": video.vcodec, "video.pix_fmt": video.pix_fmt,
                                          "video.is_depth_map": False, "has_audio": False}
        for k, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                         ("index", "int64"), ("task_index", "int64")):
            features[k] = {"dtype": dtype, "shape": [1], "names": None}
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": len(episodes),
                "total_frames": int(starts[-1]), "total_tasks": len(tasks), "chunks_size": 1000,
                "data_files_size_in_mb": 100, "video_files_size_in_mb": 200, "fps": fps,
                "splits": {"train": f"0:{len(episodes)}"}, "data_path": DATA_PATH,
                "video_path": VIDEO_PATH if video_keys else None, "features": features}
        (tmp / INFO).write_text(json.dumps(info, indent=4))
        (tmp / "meta/stats.json").write_text(json.dumps(stats, indent=4))
        side_doc = {**dict(side or {}), "episodes": [ep.extra for ep in episodes]}
        (tmp / SIDE_FILE).write_text(json.dumps(side_doc, indent=2))
        if root.exists():
            shutil.rmtree(root)
        os.replace(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return root
