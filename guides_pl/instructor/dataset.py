"""Instruction fine-tuning data: (image, robot state, task) → "Condition: ... / Next Action: ...".

Reads labeled robomimic HDF5s (`guides-pl label` output). The prompt excludes δM^t (paper,
stage 2). Unparsed steps are skipped. Batches are lists (images (H, W, 3) uint8, state dicts,
strings); the module turns them into tensors with its own processor, so one data module serves
any VLM.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import lightning.pytorch as pl
import numpy as np
from torch.utils.data import ConcatDataset, DataLoader, Dataset

from guides_pl.data import schema
from guides_pl.instructor.demo_io import demo_names, env_name_and_task
from guides_pl.instructor.prompt import format_answer

STATE_KEYS = (schema.EEF_POS, schema.EEF_QUAT, schema.GRIPPER_QPOS)


def collate_instructions(samples: list[dict[str, Any]]) -> dict[str, list[Any]]:
    """List-of-dicts → dict-of-lists (no tensors: the model's processor does that)."""
    return {k: [s[k] for s in samples] for k in samples[0]}


def check_demo(path: Path, name: str, demo: Any, image_key: str | None) -> None:
    """One demo group holds what the Instructor trains on: the camera `image_key` (first: a
    low-dim file has none), the robot state, the labels. Raises `DatasetError` naming the file,
    the demo and the key, with the command that makes the missing part."""
    from guides_pl.data.validate import DatasetError

    obs = demo.get(schema.KEY_OBS)
    keys = sorted(obs) if obs is not None else []
    if image_key is not None and image_key not in keys:
        cams = [k for k in keys if k.endswith(schema.IMAGE_SUFFIX)]
        have = f"its cameras are {cams}" if cams else "it has no camera images (a low-dim file)"
        raise DatasetError(
            f"no '{image_key}' (the Instructor config's data.image_key); {have}: render them from the file's "
            f"states with `guides-pl render --data {path} --cameras {image_key.removesuffix(schema.IMAGE_SUFFIX)}`, "
            "or set data.init_args.image_key",
            file=path, demo=name, key=f"{schema.KEY_OBS}/{image_key}")
    missing = [k for k in (schema.EEF_POS, schema.GRIPPER_QPOS) if k not in keys]
    if missing:
        raise DatasetError(f"no robot state {missing} (the Instructor's prompt reads it)", file=path, demo=name,
                           key=f"{schema.KEY_OBS}/{missing[0]}")
    if schema.INSTRUCTIONS_GROUP not in demo:
        raise DatasetError(f"no labels; run `guides-pl label --data {path}` first", file=path, demo=name,
                           key=schema.INSTRUCTIONS_GROUP)


class InstructionDataset(Dataset):
    """Every labeled step of the given demos, held in memory.

    Args:
        path: labeled HDF5.
        demos: demo names (default: all).
        image_key: obs key of the camera (e.g. "agentview_image"), or None for text-only.
        stride: keep every `stride`-th step.
    """

    def __init__(self, path: str | Path, demos: Sequence[str] | None = None, image_key: str | None = "agentview_image",
                 stride: int = 1) -> None:
        self.path = Path(path)
        self.samples: list[dict[str, Any]] = []
        with h5py.File(self.path, "r") as f:
            _, task = env_name_and_task(f)
            names = list(demos) if demos is not None else demo_names(f)
            for name in names:
                g = f[schema.DATA_GROUP][name]
                obs = g[schema.KEY_OBS]
                check_demo(self.path, name, g, image_key)
                ig = g[schema.INSTRUCTIONS_GROUP]
                cond = ig[schema.KEY_CONDITION].asstr()[()]
                act = ig[schema.KEY_NEXT_ACTION].asstr()[()]
                ok = np.asarray(ig[schema.KEY_PARSED][()], dtype=bool)
                low = {k: np.asarray(obs[k]) for k in STATE_KEYS if k in obs}
                imgs = np.asarray(obs[image_key]) if image_key is not None else None
                for t in range(0, len(ok), max(1, stride)):
                    if not ok[t]:
                        continue
                    self.samples.append({
                        "image": imgs[t] if imgs is not None else None,
                        "state": {k: v[t] for k, v in low.items()},
                        "task": task,
                        "answer": format_answer(str(cond[t]), str(act[t])),
                        "condition": str(cond[t]),
                        "next_action": str(act[t]),
                        "file": str(self.path),
                        "demo": name,
                        "t": t,
                    })

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.samples[i]


def _names(arr: np.ndarray) -> list[str]:
    return [x.decode() if isinstance(x, bytes) else str(x) for x in arr]


def split_demos(path: str | Path, val_fraction: float = 0.2) -> tuple[list[str], list[str]]:
    """(train, valid) demo names: `mask/train` / `mask/valid` when the file has them, else the
    last `val_fraction` of demos (at least one) held out."""
    with h5py.File(path, "r") as f:
        if schema.MASK_GROUP in f and "train" in f[schema.MASK_GROUP] and "valid" in f[schema.MASK_GROUP]:
            m = f[schema.MASK_GROUP]
            return _names(m["train"][()]), _names(m["valid"][()])
        names = demo_names(f)
    n_val = max(1, int(round(len(names) * val_fraction))) if len(names) > 1 else 0
    return names[: len(names) - n_val], names[len(names) - n_val :]


class InstructorDataModule(pl.LightningDataModule):
    """Train/valid instruction data from one labeled HDF5, or several (one Instructor over many
    tasks or more demos than the policy sees: each sample carries its own file's task text).

    Args:
        data_path: labeled HDF5, or a list of them (each split on its own).
        image_key: camera obs key, or None.
        batch_size: samples per batch.
        val_fraction: held-out demo fraction when the file has no `mask/valid`.
        stride: keep every `stride`-th step (consecutive steps are near-duplicates).
        train_demos / val_demos: explicit demo lists (override the split; one file only).
        retrieval_share: fraction of training prompts that carry `retrieval_k` retrieved
            (condition, action) examples from the other training demos, of which
            `retrieval_wrong_rate` are wrong and `retrieval_irrelevant_rate` irrelevant
            (`guides_pl.instructor.retrieval_aug`); 0 (the default): plain prompts. Validation
            prompts stay plain.
    """

    def __init__(self, data_path: str | list[str], image_key: str | None = "agentview_image", batch_size: int = 16,
                 val_fraction: float = 0.2, stride: int = 1, train_demos: list[str] | None = None,
                 val_demos: list[str] | None = None, num_workers: int = 0, retrieval_share: float = 0.0,
                 retrieval_k: int = 2, retrieval_wrong_rate: float = 0.15, retrieval_irrelevant_rate: float = 0.15,
                 retrieval_seed: int = 0) -> None:
        super().__init__()
        self.save_hyperparameters()
        from guides_pl.instructor.retrieval_aug import RetrievalAugmentation

        self.retrieval = RetrievalAugmentation(retrieval_share, retrieval_k, retrieval_wrong_rate,
                                               retrieval_irrelevant_rate, retrieval_seed)  # bad rates fail here
        self.train_set: InstructionDataset | None = None
        self.val_set: InstructionDataset | None = None

    def setup(self, stage: str | None = None) -> None:
        h = self.hparams
        paths = [h.data_path] if isinstance(h.data_path, str | Path) else list(h.data_path)
        if not paths:
            raise ValueError("InstructorDataModule: data_path is an empty list")
        if len(paths) > 1 and (h.train_demos or h.val_demos is not None):
            raise ValueError("InstructorDataModule: train_demos / val_demos name demos of one file; "
                             f"data_path lists {len(paths)} files")
        trains: list[InstructionDataset] = []
        vals: list[InstructionDataset] = []
        for path in paths:
            if not Path(path).exists():
                raise FileNotFoundError(f"InstructorDataModule: data_path {path} does not exist")
            train, val = split_demos(path, h.val_fraction)
            train = h.train_demos or train
            val = h.val_demos if h.val_demos is not None else val
            trains.append(InstructionDataset(path, train, h.image_key, h.stride))
            if val:
                vals.append(InstructionDataset(path, val, h.image_key, h.stride))
        self.train_set = trains[0] if len(trains) == 1 else ConcatDataset(trains)
        if self.retrieval.share > 0:
            from guides_pl.instructor.retrieval_aug import ExamplePool, RetrievalAugmentedDataset

            pool = ExamplePool(s for ds in trains for s in ds.samples)
            self.train_set = RetrievalAugmentedDataset(self.train_set, pool, self.retrieval)
        self.val_set = None if not vals else vals[0] if len(vals) == 1 else ConcatDataset(vals)

    def train_dataloader(self) -> DataLoader:
        return DataLoader(self.train_set, batch_size=self.hparams.batch_size, shuffle=True,
                          collate_fn=collate_instructions, num_workers=self.hparams.num_workers)

    def val_dataloader(self) -> DataLoader | list:
        if self.val_set is None or len(self.val_set) == 0:
            return []
        return DataLoader(self.val_set, batch_size=self.hparams.batch_size, shuffle=False,
                          collate_fn=collate_instructions, num_workers=self.hparams.num_workers)
