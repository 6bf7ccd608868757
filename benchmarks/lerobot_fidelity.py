"""Fidelity of guides-pl's LeRobot reader: a dataset written by LeRobot's own writer, read by us,
gives the windows LeRobot's `LeRobotDataset` gives (benchmarks/lerobot_reference.py saved them).

    python benchmarks/lerobot_fidelity.py --root /tmp/lerobot_work/lerobot_written \\
        --items /tmp/lerobot_work/lerobot_items.pt [--hdf5 lift3.hdf5]

Our side is the training path itself: the folder is converted by `lerobot_to_hdf5`, framed by
`load_frames` + `WindowDataset` (robomimic's windows and pad masks) over every demo in order, so
sample i is LeRobot's index i. Low-dim features must match exactly, pad masks exactly (ours is
`~is_pad`); video frames are compared as uint8 pixels (LeRobot's float [0, 1] × 255) and the largest
difference is printed, with, given `--hdf5`, both sides' error against the source pixels.
Prints one `RESULT {json}` line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

from guides_pl.data.convert import feature_to_obs, lerobot_to_hdf5
from guides_pl.data.dataset import WindowDataset, load_frames
from guides_pl.data.validate import open_readonly, read_file_meta


def our_windows(root: Path, frame_stack: int, seq_length: int, keys: list[str]) -> tuple[dict, np.ndarray]:
    with tempfile.TemporaryDirectory() as tmp:
        path = lerobot_to_hdf5(root, Path(tmp) / "converted.hdf5")
        with open_readonly(path) as f:
            meta = read_file_meta(f, path)
        low = [k for k in keys if not k.endswith("_image") and k not in ("actions", "states")]
        rgb = [k for k in keys if k.endswith("_image")]
        store = load_frames([meta], [meta.demos], low, rgb, cache_mode="all")
        ds = WindowDataset(store, range(len(meta.demos)), [meta.task_description], frame_stack, seq_length)
        batch = ds.__getitems__(list(range(len(ds))))
    return {**batch["obs"], "actions": batch["actions"]}, batch["pad_mask"]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--items", type=Path, required=True)
    p.add_argument("--hdf5", type=Path, help="the source file (pixel error of each side against it)")
    args = p.parse_args()
    ref = torch.load(args.items, weights_only=True)
    fs, sl = ref["meta"]["frame_stack"], ref["meta"]["seq_length"]
    names = {n: ("actions" if n == "action" else feature_to_obs(n)) for n in ref["items"] if n not in ("sim_state", "next.reward")}
    ours, pad = our_windows(args.root, fs, sl, list(names.values()))
    report: dict = {"frames": int(len(pad)), "frame_stack": fs, "seq_length": sl,
                    "video_backend": ref["meta"]["video_backend"], "low_dim_exact": {}, "pad_mask_exact": {}}
    for name, key in names.items():
        theirs = ref["items"][name].numpy()
        mine = ours[key]
        report["pad_mask_exact"][name] = bool(np.array_equal(pad, ~ref["is_pad"][name].numpy()))
        if key.endswith("_image"):  # ours: (S, T, 3, H, W) uint8 CHW from the store; LeRobot's float [0, 1]
            theirs_u8 = np.round(theirs * 255.0).astype(np.int64)
            diff = np.abs(mine.astype(np.int64) - theirs_u8)
            report[f"{name}_max_abs_diff_uint8"] = int(diff.max())
            report[f"{name}_mean_abs_diff_uint8"] = float(diff.mean())
        else:
            # LeRobot returns float32 tensors; the converted file keeps the written dtype, our
            # windows are float32 (the batch contract): compare in float32
            report["low_dim_exact"][name] = bool(np.array_equal(mine.astype(np.float32), theirs.astype(np.float32)))
    if args.hdf5:
        with open_readonly(args.hdf5) as f:
            meta = read_file_meta(f, args.hdf5)
            for name, key in names.items():
                if key.endswith("_image"):
                    src = np.concatenate([f["data"][d]["obs"][key][()] for d in meta.demos]).astype(np.int64)
                    cur = ours[key][:, fs - 1].transpose(0, 2, 3, 1).astype(np.int64)
                    lr = np.round(ref["items"][name][:, fs - 1].numpy() * 255).transpose(0, 2, 3, 1).astype(np.int64)
                    report[f"{name}_codec_max_abs_err_ours_vs_source"] = int(np.abs(cur - src).max())
                    report[f"{name}_codec_max_abs_err_lerobot_vs_source"] = int(np.abs(lr - src).max())
    print("RESULT " + json.dumps(report))


if __name__ == "__main__":
    main()
