"""Windowed samples from robomimic HDF5 demos, gathered a whole batch at a time.

All demos of all files are concatenated frame-wise into one store per key (in memory, or read
from HDF5 on demand). Every sample's window of `T = frame_stack - 1 + seq_length` global frame
indices is precomputed once, with robomimic's padding (repeat the first/last frame), so a batch
is one numpy fancy-index per key (`WindowDataset.__getitems__`) instead of per-item dict
building and collation.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from guides_pl.data import schema
from guides_pl.data.validate import FileMeta, check_demo, check_finite, check_shape_consistency, open_readonly


class H5Frames:
    """One key's frames across demos, read from HDF5 when gathered (cache modes "low_dim"/"none").

    File handles open lazily and per process, so DataLoader workers never share one.
    """

    def __init__(self, parts: list[tuple[str, str]], offsets: np.ndarray, to_chw: bool, dtype: np.dtype):
        self.parts, self.offsets, self.to_chw, self.dtype = parts, offsets, to_chw, dtype
        self._files: dict[str, h5py.File] = {}
        self._pid = os.getpid()

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_files": {}}

    def _dataset(self, i: int) -> h5py.Dataset:
        if self._pid != os.getpid():  # forked: the parent's handles are not ours
            self._files, self._pid = {}, os.getpid()
        path, key = self.parts[i]
        if path not in self._files:
            self._files[path] = open_readonly(path)
        return self._files[path][key]

    def __getitem__(self, idx: np.ndarray) -> np.ndarray:
        """Frames at global indices `idx` (any shape) → (*idx.shape, *frame_shape)."""
        flat, inverse = np.unique(idx.reshape(-1), return_inverse=True)
        demo_of = np.searchsorted(self.offsets, flat, side="right") - 1
        chunks = []
        for d in np.unique(demo_of):
            local = flat[demo_of == d] - self.offsets[d]
            chunks.append(self._dataset(int(d))[local.tolist()])  # h5py wants increasing indices
        out = np.concatenate(chunks)[inverse].astype(self.dtype, copy=False)
        if self.to_chw:
            out = out.transpose(0, 3, 1, 2)
        return np.ascontiguousarray(out).reshape(*idx.shape, *out.shape[1:])


Frames = np.ndarray | H5Frames


@dataclass
class FrameStore:
    """Frames of every loaded demo, concatenated; demo i holds global frames offsets[i]:offsets[i+1].

    Attributes:
        obs: {key: (N_total, D) float32, or (N_total, 3, H, W) uint8 for images}.
        actions: (N_total, A) float32.
        condition, next_action: (N_total,) str arrays of per-step labels, or None.
    """

    demo_file: np.ndarray
    demo_name: list[str]
    offsets: np.ndarray
    obs: dict[str, Frames]
    actions: Frames
    low_dim_keys: list[str]
    rgb_keys: list[str]
    condition: np.ndarray | None = None
    next_action: np.ndarray | None = None

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    def frame_range(self, demo_ids: Sequence[int]) -> np.ndarray:
        """Global frame indices of the given demos, (N,)."""
        return np.concatenate([np.arange(self.offsets[d], self.offsets[d + 1]) for d in demo_ids])

    def frame_shape(self, key: str) -> tuple[int, ...]:
        arr = self.obs[key]
        return tuple(arr.shape[1:]) if isinstance(arr, np.ndarray) else tuple(arr[np.zeros(1, np.int64)].shape[1:])


def load_frames(
    metas: Sequence[FileMeta],
    demos: Sequence[Sequence[str]],
    low_dim_keys: Sequence[str],
    rgb_keys: Sequence[str],
    cache_mode: str = "all",
    with_instructions: bool = False,
) -> FrameStore:
    """Read and check `demos[i]` of file `metas[i]` for every i.

    Low-dim obs and actions are always read once (to check for NaN/Inf and compute statistics);
    images are read into memory only with cache_mode "all". Raises `DatasetError`.
    """
    if cache_mode not in ("all", "low_dim", "none"):
        raise ValueError(f"cache_mode must be 'all', 'low_dim' or 'none', got {cache_mode!r}")
    lengths, demo_file, demo_name = [], [], []
    low: dict[str, list[np.ndarray]] = {k: [] for k in (*low_dim_keys, schema.KEY_ACTIONS)}
    img: dict[str, list[np.ndarray]] = {k: [] for k in rgb_keys}
    img_parts: dict[str, list[tuple[str, str]]] = {k: [] for k in rgb_keys}
    labels: dict[str, list[np.ndarray]] = {schema.KEY_CONDITION: [], schema.KEY_NEXT_ACTION: []}
    shapes: dict[str, tuple[tuple[int, ...], str, str]] = {}
    for file_id, (meta, file_demos) in enumerate(zip(metas, demos, strict=True)):
        with open_readonly(meta.path) as f:
            for demo in file_demos:
                n = check_demo(f, meta.path, demo, low_dim_keys, rgb_keys, with_instructions)
                grp = f[schema.DATA_GROUP][demo]
                for key in low:
                    where = key if key == schema.KEY_ACTIONS else f"{schema.KEY_OBS}/{key}"
                    x = grp[where][()]
                    check_finite(x, meta.path, demo, where)
                    x = x.astype(np.float32, copy=False).reshape(n, -1) if x.ndim == 1 else x.astype(np.float32)
                    check_shape_consistency(shapes, where, x.shape[1:], meta.path, demo)
                    low[key].append(x)
                for key in rgb_keys:
                    where = f"{schema.KEY_OBS}/{key}"
                    check_shape_consistency(shapes, where, grp[where].shape[1:], meta.path, demo)
                    img_parts[key].append((str(meta.path), f"{schema.DATA_GROUP}/{demo}/{where}"))
                    if cache_mode == "all":
                        img[key].append(np.ascontiguousarray(grp[where][()].transpose(0, 3, 1, 2)))
                if with_instructions:
                    instr = grp[schema.INSTRUCTIONS_GROUP]
                    for key in labels:
                        labels[key].append(np.asarray(instr[key].asstr()[()], dtype=object))
                lengths.append(n)
                demo_file.append(file_id)
                demo_name.append(demo)
    if not lengths:
        raise ValueError("no demos selected to load")
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    obs: dict[str, Frames] = {k: np.concatenate(low[k]) for k in low_dim_keys}
    for key in rgb_keys:
        obs[key] = (
            np.concatenate(img[key]) if cache_mode == "all" else H5Frames(img_parts[key], offsets, True, np.uint8)
        )
    return FrameStore(
        demo_file=np.asarray(demo_file, dtype=np.int64),
        demo_name=demo_name,
        offsets=offsets,
        obs=obs,
        actions=np.concatenate(low[schema.KEY_ACTIONS]),
        low_dim_keys=list(low_dim_keys),
        rgb_keys=list(rgb_keys),
        condition=np.concatenate(labels[schema.KEY_CONDITION]) if with_instructions else None,
        next_action=np.concatenate(labels[schema.KEY_NEXT_ACTION]) if with_instructions else None,
    )


def uncache_low_dim(store: FrameStore, metas: Sequence[FileMeta]) -> None:
    """cache_mode "none": replace in-memory low-dim arrays (kept only for statistics) by HDF5 reads."""
    def parts(where: str) -> list[tuple[str, str]]:
        return [
            (str(metas[fid].path), f"{schema.DATA_GROUP}/{demo}/{where}")
            for fid, demo in zip(store.demo_file, store.demo_name, strict=True)
        ]

    for key in store.low_dim_keys:
        store.obs[key] = H5Frames(parts(f"{schema.KEY_OBS}/{key}"), store.offsets, False, np.float32)
    store.actions = H5Frames(parts(schema.KEY_ACTIONS), store.offsets, False, np.float32)


def window_index(
    lengths: np.ndarray,
    offsets: np.ndarray,
    frame_stack: int,
    seq_length: int,
    pad_frame_stack: bool = True,
    pad_seq_length: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """robomimic's `SequenceDataset` windows as arrays.

    Returns:
        frames (S, T) int64 global frame indices (padding repeats the first/last frame),
        pad_mask (S, T) bool (True = a real step), demo (S,) int64 index of each sample's demo;
        T = frame_stack - 1 + seq_length, and the current step is column frame_stack - 1.
    """
    if frame_stack < 1 or seq_length < 1:
        raise ValueError(f"frame_stack and seq_length must be >= 1, got {frame_stack}, {seq_length}")
    t = np.arange(frame_stack - 1 + seq_length) - (frame_stack - 1)
    frames, masks, demo_of = [], [], []
    for d, n in enumerate(lengths):
        first = 0 if pad_frame_stack else frame_stack - 1
        last = n - 1 if pad_seq_length else n - seq_length
        if last < first:
            warnings.warn(
                f"demo {d} has {n} steps, too few for frame_stack={frame_stack}, seq_length={seq_length} "
                "without padding; it is skipped",
                stacklevel=2,
            )
            continue
        local = np.arange(first, last + 1)[:, None] + t[None, :]
        masks.append((local >= 0) & (local < n))
        frames.append(offsets[d] + np.clip(local, 0, n - 1))
        demo_of.append(np.full(len(local), d, dtype=np.int64))
    if not frames:
        raise ValueError("no demo is long enough for the requested windows")
    return np.concatenate(frames).astype(np.int64), np.concatenate(masks), np.concatenate(demo_of)


class WindowDataset(Dataset):
    """Samples of a subset of a `FrameStore`'s demos, windowed like robomimic's `SequenceDataset`.

    `dataset[indices]` via `__getitems__` returns a whole batch of numpy arrays; `collate_windows`
    turns it into the batch contract of docs/architecture.md ("Batches").
    """

    def __init__(
        self,
        store: FrameStore,
        demo_ids: Sequence[int],
        task_names: Sequence[str],
        frame_stack: int = 10,
        seq_length: int = 1,
        pad_frame_stack: bool = True,
        pad_seq_length: bool = True,
    ):
        self.store, self.task_names = store, list(task_names)
        self.demo_ids = np.asarray(demo_ids, dtype=np.int64)
        self.frame_stack, self.seq_length = frame_stack, seq_length
        frames, pad, local_demo = window_index(
            store.lengths[self.demo_ids], store.offsets[self.demo_ids], frame_stack, seq_length,
            pad_frame_stack, pad_seq_length,
        )
        self.frames, self.pad_mask = frames, pad
        self.sample_demo = self.demo_ids[local_demo]
        self.task_id = store.demo_file[self.sample_demo]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitems__(self, indices: Sequence[int]) -> dict[str, Any]:
        """A batch as numpy: obs {key: (B, T, *shape)}, actions (B, T, A), pad_mask (B, T), ..."""
        i = np.asarray(indices, dtype=np.int64)
        frames = self.frames[i]
        batch: dict[str, Any] = {
            "obs": {k: v[frames] for k, v in self.store.obs.items()},
            "actions": self.store.actions[frames],
            "pad_mask": self.pad_mask[i],
            "task_id": self.task_id[i],
        }
        batch["task"] = [self.task_names[t] for t in batch["task_id"]]
        if self.store.condition is not None:
            current = frames[:, self.frame_stack - 1]
            batch["condition"] = self.store.condition[current].tolist()
            batch["next_action"] = self.store.next_action[current].tolist()
        return batch

    def __getitem__(self, index: int) -> dict[str, Any]:
        """One sample (no batch axis), for code that indexes the dataset directly."""
        return _unbatch(self.__getitems__([index]))


def _unbatch(batch: dict[str, Any]) -> dict[str, Any]:
    return {k: (_unbatch(v) if isinstance(v, dict) else v[0]) for k, v in batch.items()}


def _stack(samples: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in samples[0].items():
        if isinstance(v, dict):
            out[k] = _stack([s[k] for s in samples])
        elif isinstance(v, str):
            out[k] = [s[k] for s in samples]
        else:
            out[k] = np.stack([s[k] for s in samples])
    return out


def collate_windows(data: dict[str, Any] | list[dict[str, Any]], uint8_images: bool = False) -> dict[str, Any]:
    """numpy batch (from `__getitems__`) or list of samples → torch batch.

    Low-dim obs and actions become float32 (B, T, D); uint8 images (B, T, 3, H, W) become float in
    [0, 1] (or stay uint8 with `uint8_images`, for `images_to_float` on the device); pad_mask
    (B, T) bool; task_id (B,) long; strings stay lists.
    """
    batch = data if isinstance(data, dict) else _stack(data)
    obs = {}
    for k, v in batch["obs"].items():
        if v.dtype == np.uint8:
            # One fused cast-and-scale pass; numpy's is ~1.5x faster than torch's .float().div_().
            obs[k] = torch.from_numpy(v if uint8_images else np.divide(v, np.float32(255), dtype=np.float32))
        else:
            obs[k] = torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32))
    out: dict[str, Any] = {
        "obs": obs,
        "actions": torch.from_numpy(np.ascontiguousarray(batch["actions"], dtype=np.float32)),
        "pad_mask": torch.from_numpy(np.asarray(batch["pad_mask"], dtype=bool)),
        "task": list(batch["task"]),
        "task_id": torch.from_numpy(np.asarray(batch["task_id"], dtype=np.int64)),
    }
    for key in ("condition", "next_action"):
        if key in batch:
            out[key] = list(batch[key])
    return out


def images_to_float(batch: dict[str, Any]) -> dict[str, Any]:
    """Turn uint8 image tensors of a batch into float in [0, 1], in place, wherever they are."""
    for k, v in batch["obs"].items():
        if isinstance(v, torch.Tensor) and v.dtype == torch.uint8:
            batch["obs"][k] = v.float().div_(255.0)
    return batch
