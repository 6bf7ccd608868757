"""`RobomimicDataModule`: robomimic HDF5 demos (one file per task) as Lightning batches.

Batches follow docs/architecture.md ("Batches"): raw float32 obs and actions windowed like
robomimic's `SequenceDataset`, pad_mask, task strings and ids, and per-step instruction labels
when the files have them. Normalization statistics come from the training split only and travel
in every checkpoint through `state_dict()`.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import lightning.pytorch as pl
import numpy as np
import torch
from torch.utils.data import DataLoader

from guides_pl.data import schema
from guides_pl.data.dataset import (
    WindowDataset,
    collate_windows,
    images_to_float,
    load_frames,
    uncache_low_dim,
)
from guides_pl.data.loader import EpochSampler, ResumableDataLoader
from guides_pl.data.normalization import NormalizationStats
from guides_pl.data.validate import DatasetError, FileMeta, open_readonly, read_file_meta, split_demos

log = logging.getLogger(__name__)

CacheMode = Literal["all", "low_dim", "none"]


class RobomimicDataModule(pl.LightningDataModule):
    """Train/valid windows from one or more robomimic HDF5 files (several files = multi-task).

    Args:
        paths: one file or a list; file i gets task_id i.
        obs_keys: low-dim observation keys (default `schema.DEFAULT_LOW_DIM_KEYS`); image keys
            (`*_image`) listed here are treated as `rgb_keys`.
        rgb_keys: camera keys stored (N, H, W, 3) uint8; batches give (B, T, 3, H, W) in [0, 1].
        frame_stack: observation history; the current step is window index frame_stack - 1.
        seq_length: steps from the current one onward (the action horizon of chunked policies).
        pad_frame_stack, pad_seq_length: repeat the first/last frame like robomimic does.
        train_filter_key, valid_filter_key: `mask/<key>` demo lists; files without a `mask`
            group are split by `split_ratio` with `split_seed` instead. None = all demos / none.
        max_train_demos: use only the first N demos of each file's training split (file order),
            e.g. to give a base fewer demos than the file holds (robomimic ships N-percent filter
            keys for the same purpose); None = all. Validation demos are unchanged.
        cache_mode: "all" (everything in memory), "low_dim" (images read from disk), "none".
        with_instructions: add `condition` / `next_action` at the current step; None = when every
            file has `instructions`, True = require them.
        uint8_images: let the loader yield uint8 images and convert them to float in
            `on_after_batch_transfer`, i.e. on the accelerator after a 4x smaller transfer; the
            LightningModule still sees float images in [0, 1].
        seed: seed of the training shuffle. The order depends only on (seed, epoch), so resume
            needs no sampler state; `seed_everything` does not change it: set both to vary a run
            (`guides-pl experiment` adds each training seed to it).

    Attributes:
        epoch_every_n_steps: robomimic's epoch: this many batches per process per training epoch,
            drawn by an `EpochSampler` that repeats the shuffled training set as often as needed
            (None: one pass). The LightningModule being fit sets it in its `setup` (its
            `epoch_every_n_steps`, or the base checkpoint's for a fine-tune; see
            `guides_pl.policies.epochs.define_epoch`), so checkpoints and data agree on the unit.
    """

    def __init__(
        self,
        paths: str | list[str],
        obs_keys: list[str] | None = None,
        rgb_keys: list[str] | None = None,
        frame_stack: int = 10,
        seq_length: int = 1,
        pad_frame_stack: bool = True,
        pad_seq_length: bool = True,
        train_filter_key: str | None = schema.MASK_TRAIN,
        valid_filter_key: str | None = schema.MASK_VALID,
        split_ratio: float = 0.1,
        split_seed: int = 0,
        max_train_demos: int | None = None,
        cache_mode: CacheMode = "all",
        batch_size: int = 100,
        num_workers: int = 0,
        persistent_workers: bool | None = None,
        pin_memory: bool = False,
        with_instructions: bool | None = None,
        uint8_images: bool = False,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.paths = [Path(p).expanduser() for p in ([paths] if isinstance(paths, str | Path) else paths)]
        if not self.paths:
            raise ValueError("RobomimicDataModule needs at least one HDF5 path")
        keys = list(schema.DEFAULT_LOW_DIM_KEYS if obs_keys is None else obs_keys)
        self.low_dim_keys = [k for k in keys if not schema.is_image_key(k)]
        self.rgb_keys = list(dict.fromkeys([*(rgb_keys or []), *(k for k in keys if schema.is_image_key(k))]))
        if frame_stack < 1 or seq_length < 1:
            raise ValueError(f"frame_stack and seq_length must be >= 1, got {frame_stack}, {seq_length}")
        if cache_mode not in ("all", "low_dim", "none"):
            raise ValueError(f"cache_mode must be 'all', 'low_dim' or 'none', got {cache_mode!r}")
        if not 0.0 <= split_ratio < 1.0:
            raise ValueError(f"split_ratio must be in [0, 1), got {split_ratio}")
        self.frame_stack, self.seq_length = frame_stack, seq_length
        self.pad_frame_stack, self.pad_seq_length = pad_frame_stack, pad_seq_length
        self.train_filter_key, self.valid_filter_key = train_filter_key, valid_filter_key
        self.split_ratio, self.split_seed = split_ratio, split_seed
        if max_train_demos is not None and max_train_demos < 1:
            raise ValueError(f"max_train_demos must be >= 1 or None, got {max_train_demos}")
        self.max_train_demos = max_train_demos
        self.cache_mode, self.batch_size, self.num_workers = cache_mode, batch_size, num_workers
        self.persistent_workers = num_workers > 0 if persistent_workers is None else persistent_workers
        self.pin_memory, self.seed = pin_memory, seed
        self.with_instructions_arg = with_instructions
        self.uint8_images = uint8_images
        self.epoch_every_n_steps: int | None = None
        # Where the training loader stood when the checkpoint was written, applied to the next
        # training loader: Lightning restores a loader's own state only when it builds the loader
        # after the restore, not when `estimated_stepping_batches` (a per-step LR schedule) built it.
        self._train_loader: ResumableDataLoader | None = None
        self._pending_train_position: dict[str, int] | None = None

        self.stats: NormalizationStats | None = None
        self.shape_meta: dict[str, Any] = {}
        self.env_args: dict[str, Any] = {}
        self.env_args_per_file: list[dict[str, Any]] = []
        self.task_descriptions: list[str] = []
        self.with_instructions = False
        self.train_dataset: WindowDataset | None = None
        self.val_dataset: WindowDataset | None = None

    # -- Lightning hooks -------------------------------------------------------------------------
    def prepare_data(self) -> None:
        """Fail early, naming the file, when a dataset does not exist. (The envs layer's
        `CollectingDataModule` collects missing files here first.)"""
        for path in self.paths:
            if not path.exists():
                raise DatasetError("no such file (collect it with `guides-pl collect`, or use "
                                   "CollectingDataModule with collect_if_missing)", file=path)

    def setup(self, stage: str | None = None) -> None:
        if self.train_dataset is not None:
            return
        metas: list[FileMeta] = []
        for path in self.paths:
            with open_readonly(path) as f:
                metas.append(read_file_meta(f, path))
        self.with_instructions = self._resolve_instructions(metas)
        splits = [
            split_demos(m, self.train_filter_key, self.valid_filter_key, self.split_ratio, self.split_seed)
            for m in metas
        ]
        if self.max_train_demos is not None:
            splits = [(train[: self.max_train_demos], val) for train, val in splits]
        for meta, (train, _) in zip(metas, splits, strict=True):
            if not train:
                raise DatasetError(f"training split '{self.train_filter_key}' is empty", file=meta.path)
        store = load_frames(
            metas,
            [train + val for train, val in splits],
            self.low_dim_keys,
            self.rgb_keys,
            self.cache_mode,
            self.with_instructions,
        )
        n_train = [len(t) for t, _ in splits]
        starts = np.concatenate([[0], np.cumsum([len(t) + len(v) for t, v in splits])])
        train_ids = [int(s + j) for s, n in zip(starts, n_train, strict=False) for j in range(n)]
        val_ids = [int(s + n + j) for s, n, (_, v) in zip(starts, n_train, splits, strict=False) for j in range(len(v))]

        if self.stats is None:  # restored stats (load_state_dict) win over recomputing
            frames = store.frame_range(train_ids)
            self.stats = NormalizationStats.compute(
                {k: store.obs[k][frames] for k in self.low_dim_keys}, store.actions[frames]
            )
        if self.cache_mode == "none":
            uncache_low_dim(store, metas)

        self.env_args_per_file = [m.env_args for m in metas]
        self.env_args = metas[0].env_args
        self.task_descriptions = [m.task_description for m in metas]
        self.shape_meta = {
            "obs": {k: store.frame_shape(k) for k in (*self.low_dim_keys, *self.rgb_keys)},
            "action_dim": int(store.actions[np.zeros(1, np.int64)].shape[-1]),
            "obs_modalities": {"low_dim": list(self.low_dim_keys), "rgb": list(self.rgb_keys)},
        }
        window = dict(
            frame_stack=self.frame_stack,
            seq_length=self.seq_length,
            pad_frame_stack=self.pad_frame_stack,
            pad_seq_length=self.pad_seq_length,
        )
        self.train_dataset = WindowDataset(store, train_ids, self.task_descriptions, **window)
        self.val_dataset = WindowDataset(store, val_ids, self.task_descriptions, **window) if val_ids else None
        log.info(
            "RobomimicDataModule: %d files, %d train / %d valid demos, %d / %d windows",
            len(metas), len(train_ids), len(val_ids), len(self.train_dataset),
            len(self.val_dataset) if self.val_dataset else 0,
        )

    def _resolve_instructions(self, metas: Sequence[FileMeta]) -> bool:
        if self.with_instructions_arg is False:
            return False
        if self.with_instructions_arg is None:
            return all(m.has_instructions for m in metas)
        for m in metas:
            if not m.has_instructions:
                raise DatasetError(
                    "with_instructions=True but some demos have no labels (run `guides-pl label`)",
                    file=m.path,
                    key=schema.INSTRUCTIONS_GROUP,
                )
        return True

    def _loader(self, dataset: WindowDataset, shuffle: bool, **kwargs: Any) -> ResumableDataLoader:
        return ResumableDataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=shuffle,
            seed=self.seed,
            **kwargs,
            num_workers=self.num_workers,
            persistent_workers=self.persistent_workers and self.num_workers > 0,
            pin_memory=self.pin_memory,
            collate_fn=functools.partial(collate_windows, uint8_images=self.uint8_images),
        )

    def on_after_batch_transfer(self, batch: Any, dataloader_idx: int) -> Any:
        return images_to_float(batch) if self.uint8_images else batch

    def train_dataloader(self) -> DataLoader:
        if self.train_dataset is None:
            self.setup("fit")
        loader = self._train_loader = self._train_loader_for(self.epoch_every_n_steps)
        if self._pending_train_position:
            loader.load_state_dict(self._pending_train_position)
            self._pending_train_position = None
        return loader

    def _train_loader_for(self, steps: int | None) -> ResumableDataLoader:
        if steps is None:
            return self._loader(self.train_dataset, shuffle=True)
        trainer = self.trainer
        world = max(int(trainer.world_size), 1) if trainer is not None else 1
        # Every process draws `steps` batches: under DDP Lightning's DistributedSamplerWrapper
        # splits these indices across the ranks.
        sampler = EpochSampler(len(self.train_dataset), shuffle=True, seed=self.seed,
                               num_samples=steps * self.batch_size * world)
        # An own generator (checkpointed with the RNG states): creating the iterator then draws
        # its worker seed from here, not from the global RNG, whichever point Lightning creates
        # it at on resume.
        generator = torch.Generator().manual_seed(torch.initial_seed())
        # shuffle=False: the sampler shuffles; Lightning reads the flag to decide whether its DDP
        # sampler wrapper permutes these indices again (it must not: each rank takes its share).
        return self._loader(self.train_dataset, shuffle=False, sampler=sampler, generator=generator)

    def val_dataloader(self) -> DataLoader | list:
        if self.train_dataset is None:
            self.setup("validate")
        return self._loader(self.val_dataset, shuffle=False) if self.val_dataset is not None else []

    def test_dataloader(self) -> DataLoader | list:
        return self.val_dataloader()

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Saved into every checkpoint: normalization stats and the metadata a rollout needs."""
        return {
            "stats": self.stats.to_dict() if self.stats is not None else None,
            "shape_meta": _jsonable(self.shape_meta),
            "env_args": self.env_args,
            "task_descriptions": list(self.task_descriptions),
            "train_position": self._train_loader.state_dict() if self._train_loader is not None else {},
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if state_dict.get("stats") is not None:
            self.stats = NormalizationStats.from_dict(state_dict["stats"])
        if state_dict.get("shape_meta"):
            meta = dict(state_dict["shape_meta"])
            meta["obs"] = {k: tuple(v) for k, v in meta.get("obs", {}).items()}
            self.shape_meta = meta
        self.env_args = state_dict.get("env_args") or self.env_args
        self.task_descriptions = state_dict.get("task_descriptions") or self.task_descriptions
        self._pending_train_position = dict(state_dict.get("train_position") or {}) or None


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return [_jsonable(v) for v in x]
    return x
