"""Runs in a side environment with LeRobot (not guides-pl's): writes a robomimic HDF5's demos with
LeRobot's own writer (`LeRobotDataset.create` / `add_frame` / `save_episode` / `finalize`), then
reads every frame back through `LeRobotDataset` with the windows guides-pl uses
(`delta_timestamps` = frames -(frame_stack-1) .. seq_length-1 at 1/fps) and saves them.

    /tmp/lerobot_venv/bin/python benchmarks/lerobot_reference.py --hdf5 lift3.hdf5 \\
        --root /tmp/lerobot_work/lerobot_written --out /tmp/lerobot_work/lerobot_items.pt

Needs lerobot (0.4.4 tested), h5py and torch in that environment; imports nothing of guides-pl.
`benchmarks/lerobot_fidelity.py` compares the saved items with guides-pl's reader
(scripts/lerobot_fidelity.sh runs both).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import torch


def demos(f: h5py.File) -> list[str]:
    return sorted(f["data"], key=lambda n: int(re.sub(r"\D", "", n) or 0))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--hdf5", type=Path, required=True)
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--fps", type=int, default=20)
    p.add_argument("--frame-stack", type=int, default=10)
    p.add_argument("--seq-length", type=int, default=1)
    p.add_argument("--video-backend", default="pyav")
    args = p.parse_args()

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    with h5py.File(args.hdf5, "r") as f:
        names = demos(f)
        task = str(f["data"].attrs.get("task_description", "task"))
        first = f["data"][names[0]]
        features = {}
        for key, ds in first["obs"].items():
            if key.endswith("_image"):
                features[f"observation.images.{key[:-6]}"] = {"dtype": "video", "shape": tuple(ds.shape[1:]),
                                                              "names": ["height", "width", "channels"]}
            else:
                features[f"observation.{key}"] = {"dtype": str(ds.dtype), "shape": tuple(ds.shape[1:]), "names": None}
        for key, name in (("actions", "action"), ("states", "sim_state")):
            features[name] = {"dtype": str(first[key].dtype), "shape": tuple(first[key].shape[1:]), "names": None}
        features["next.reward"] = {"dtype": str(first["rewards"].dtype), "shape": (1,), "names": None}
        if args.root.exists():
            shutil.rmtree(args.root)
        ds = LeRobotDataset.create(repo_id="local/lerobot_written", fps=args.fps, features=features, root=args.root,
                                   robot_type="panda", use_videos=True)
        for name in names:
            demo = f["data"][name]
            n = demo["actions"].shape[0]
            for t in range(n):
                frame = {"task": task}
                for key in first["obs"]:
                    value = demo["obs"][key][t]
                    feat = f"observation.images.{key[:-6]}" if key.endswith("_image") else f"observation.{key}"
                    frame[feat] = value
                frame["action"] = demo["actions"][t]
                frame["sim_state"] = demo["states"][t]
                frame["next.reward"] = np.asarray([demo["rewards"][t]], dtype=demo["rewards"].dtype)
                ds.add_frame(frame)
            ds.save_episode()
        ds.finalize()

    keys = [k for k in features]
    offsets = [i / args.fps for i in range(-(args.frame_stack - 1), args.seq_length)]
    read = LeRobotDataset("local/lerobot_written", root=args.root, delta_timestamps={k: offsets for k in keys},
                          video_backend=args.video_backend)
    items = {k: [] for k in keys}
    pads = {k: [] for k in keys}
    for i in range(len(read)):
        item = read[i]
        for k in keys:
            items[k].append(item[k])
            pads[k].append(item[f"{k}_is_pad"])
    out = {"items": {k: torch.stack(v) for k, v in items.items()}, "is_pad": {k: torch.stack(v) for k, v in pads.items()},
           "meta": {"frame_stack": args.frame_stack, "seq_length": args.seq_length, "fps": args.fps,
                    "video_backend": args.video_backend, "features": json.dumps(features)}}
    torch.save(out, args.out)
    print(f"wrote {args.root} ({len(names)} episodes, {len(read)} frames) and {args.out}")


if __name__ == "__main__":
    main()
