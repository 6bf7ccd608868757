"""Read a LeRobot v3 dataset folder into per-episode arrays, without LeRobot.

The layout (LeRobot ≥ 0.4, `codebase_version` "v3.0"):
```
meta/info.json                      fps, features {name: {dtype, shape, names}}, data_path, video_path
meta/tasks.parquet                  task (the index) → task_index
meta/episodes/chunk-*/file-*.parquet  one row per episode: episode_index, length, tasks,
                                    data/{chunk,file}_index, videos/<key>/{chunk,file}_index,
                                    videos/<key>/from_timestamp
data/chunk-*/file-*.parquet         one row per frame: every non-video feature, timestamp,
                                    frame_index, episode_index, index, task_index
videos/<key>/chunk-*/file-*.mp4     the frames of `video` features, episodes one after another
```
Parquet is read with pyarrow, video decoded with PyAV (the `lerobot` extra). A frame of episode e
at step t is the video frame whose time is `from_timestamp(e) + timestamp(t)`, matched within
`tolerance_s` as LeRobot's reader does. Errors name the file and field.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.data.validate import DatasetError
from guides_pl.extras import require

INFO = "meta/info.json"
TASKS = "meta/tasks.parquet"
EPISODES_GLOB = "meta/episodes/chunk-*/file-*.parquet"
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance_s


def _err(path: str | Path, message: str) -> DatasetError:
    return DatasetError(message, file=path)


@dataclass
class LeRobotEpisode:
    """One episode: `frames[name]` is (N, *shape) for every feature (video frames (N, H, W, 3) uint8)."""

    index: int
    task: str
    frames: dict[str, np.ndarray]

    @property
    def length(self) -> int:
        return len(self.frames["timestamp"])


def read_info(root: str | Path) -> dict[str, Any]:
    """The checked `meta/info.json` of a LeRobot v3 dataset folder."""
    path = Path(root) / INFO
    if not path.is_file():
        raise _err(path, "missing; a LeRobot dataset folder holds meta/info.json")
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _err(path, f"not JSON ({err})") from err
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise _err(path, f"field 'codebase_version' is {version!r}; this reader reads LeRobot v3 datasets "
                           "(convert older ones with LeRobot's convert_dataset_v21_to_v30)")
    for name, typ in (("fps", (int, float)), ("features", dict), ("data_path", str)):
        if not isinstance(info.get(name), typ):
            raise _err(path, f"field {name!r} is missing or not a {typ}")
    return info


def video_keys(info: Mapping[str, Any]) -> list[str]:
    return [k for k, f in info["features"].items() if f.get("dtype") == "video"]


def _table(path: Path) -> Any:
    require("pyarrow")
    import pyarrow.parquet as pq

    if not path.is_file():
        raise _err(path, "missing (named by the dataset's meta files)")
    try:
        return pq.read_table(path)
    except Exception as err:  # pyarrow raises its own ArrowInvalid / OSError family
        raise _err(path, f"cannot be read as parquet ({err})") from err


def _column(table: Any, name: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    """A column as (N, *shape) (a scalar feature of shape [1] as (N,)), list columns flattened
    without a Python loop."""
    if name not in table.column_names:
        raise _err(path, f"column {name!r} is missing (a feature of meta/info.json)")
    col = table.column(name).combine_chunks()
    nested = False
    while hasattr(col.type, "value_type"):  # list / fixed-size list columns
        col, nested = col.flatten(), True
    arr = col.to_numpy(zero_copy_only=False)
    n = table.num_rows
    try:
        return arr.reshape((n, *shape)) if nested else arr.reshape((n,))
    except ValueError:
        raise _err(path, f"column {name!r} does not hold shape {list(shape)} per row") from None


def _images(table: Any, name: str, path: Path) -> np.ndarray:
    """An `image` feature (PNG/JPEG bytes in a struct column) as (N, H, W, 3) uint8."""
    import io

    from PIL import Image

    if name not in table.column_names:
        raise _err(path, f"column {name!r} is missing (a feature of meta/info.json)")
    try:
        blobs = table.column(name).combine_chunks().field("bytes").to_pylist()
        return np.stack([np.asarray(Image.open(io.BytesIO(b)).convert("RGB")) for b in blobs])
    except (KeyError, OSError, TypeError) as err:
        raise _err(path, f"column {name!r} does not hold encoded images ({err})") from None


def _episodes(root: Path) -> list[dict[str, Any]]:
    files = sorted(root.glob(EPISODES_GLOB))
    if not files:
        raise _err(root / 'meta/episodes', "no chunk-*/file-*.parquet episode files")
    rows: list[dict[str, Any]] = []
    for f in files:
        rows.extend(_table(f).to_pylist())
    for r in rows:
        if "episode_index" not in r:
            raise _err(files[0], "column 'episode_index' is missing")
    return sorted(rows, key=lambda r: int(r["episode_index"]))


def _tasks(root: Path) -> dict[int, str]:
    table = _table(root / TASKS)
    names = [c for c in table.column_names if c != "task_index"]
    if "task_index" not in table.column_names or not names:
        raise _err(root / TASKS, "needs a 'task_index' column and the task strings (its index)")
    text = "task" if "task" in names else names[0]
    ids, texts = table.column("task_index").to_pylist(), table.column(text).to_pylist()
    return dict(zip(map(int, ids), map(str, texts), strict=True))


class _Videos:
    """Decoded video files, each once: (frame times in s, frames (F, H, W, 3) uint8)."""

    def __init__(self) -> None:
        self._files: dict[Path, tuple[np.ndarray, np.ndarray]] = {}

    def frames(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        if path not in self._files:
            av = require("av")
            if not path.is_file():
                raise _err(path, "missing (named by meta/episodes)")
            try:
                with av.open(str(path)) as container:
                    stream = container.streams.video[0]
                    decoded = [(float(fr.time), fr.to_ndarray(format="rgb24")) for fr in container.decode(stream)]
            except av.FFmpegError as err:
                raise _err(path, f"cannot be decoded ({err})") from err
            if not decoded:
                raise _err(path, "holds no video frames")
            self._files[path] = (np.array([t for t, _ in decoded]), np.stack([f for _, f in decoded]))
        return self._files[path]


def _episode_video(videos: _Videos, root: Path, info: Mapping[str, Any], ep: Mapping[str, Any], key: str,
                   timestamps: np.ndarray, tolerance_s: float) -> np.ndarray:
    try:
        chunk, file = int(ep[f"videos/{key}/chunk_index"]), int(ep[f"videos/{key}/file_index"])
        start = float(ep[f"videos/{key}/from_timestamp"])
    except (KeyError, TypeError) as err:
        raise _err(root / 'meta/episodes', f"episode {ep['episode_index']}: field {err} of video {key!r} "
                           "is missing") from None
    path = root / str(info["video_path"]).format(video_key=key, chunk_index=chunk, file_index=file)
    times, frames = videos.frames(path)
    want = start + timestamps.astype(np.float64)
    idx = np.clip(np.searchsorted(times, want), 1, len(times) - 1)
    idx = np.where(np.abs(times[idx - 1] - want) <= np.abs(times[idx] - want), idx - 1, idx)
    worst = float(np.max(np.abs(times[idx] - want))) if len(want) else 0.0
    if worst > tolerance_s:
        raise _err(path, f"episode {ep['episode_index']} ({key}) has no frame within {tolerance_s:g} s of "
                           f"a timestamp (off by {worst:.4g} s)")
    return frames[idx]


def read_episodes(root: str | Path, tolerance_s: float = TOLERANCE_S) -> Iterator[LeRobotEpisode]:
    """Every episode of the dataset at `root`, in episode order, all features decoded."""
    root = Path(root)
    info = read_info(root)
    tasks, videos, tables = _tasks(root), _Videos(), {}
    features = info["features"]
    for ep in _episodes(root):
        e = int(ep["episode_index"])
        try:
            chunk, file = int(ep["data/chunk_index"]), int(ep["data/file_index"])
        except (KeyError, TypeError):
            raise _err(root / 'meta/episodes', f"episode {e}: field 'data/chunk_index' or "
                               "'data/file_index' is missing") from None
        path = root / info["data_path"].format(chunk_index=chunk, file_index=file)
        if path not in tables:
            tables[path] = _table(path)
        table = tables[path]
        ep_col = table.column("episode_index").to_numpy()
        rows = table.filter(ep_col == e)
        if rows.num_rows == 0:
            raise _err(path, f"no rows of episode {e}")
        frames = {name: _column(rows, name, tuple(f.get("shape") or (1,)), path)
                  for name, f in features.items() if f.get("dtype") not in ("video", "image")}
        frames.update({name: _images(rows, name, path) for name, f in features.items() if f.get("dtype") == "image"})
        order = np.argsort(frames["frame_index"], kind="stable")
        frames = {k: v[order] for k, v in frames.items()}
        for key in video_keys(info):
            frames[key] = _episode_video(videos, root, info, ep, key, frames["timestamp"], tolerance_s)
        task_ids = np.unique(frames["task_index"]) if "task_index" in frames else []
        task = tasks.get(int(task_ids[0]), "") if len(task_ids) else ""
        yield LeRobotEpisode(index=e, task=task, frames=frames)
