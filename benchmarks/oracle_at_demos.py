"""The expert oracle's label against the stored training label at replayed demo states.

Replays the first N demos of a labeled file with their own scripted expert and episode seed, asks
the expert oracle (`guides_pl.guidance.oracle`, the file's recorded labeler) at every step, and
prints the Next-Action verb agreement and exact-text agreement with the stored label (the demo
replay is checked to stay on the stored observations). tests/test_expert_oracle.py asserts this
on Lift (>= 93%); this script measures it on any task's file:

    MUJOCO_GL=egl python benchmarks/oracle_at_demos.py --data data/stackn80_img.hdf5 --demos 2
"""

from __future__ import annotations

import argparse
import json

import h5py
import numpy as np

from guides_pl.envs.factory import make_env
from guides_pl.guidance.oracle import LABEL_KEYS, ExpertOracle, replay_with_oracle
from guides_pl.instructor.demo_io import existing_labeler
from guides_pl.instructor.labelers import action_verb, kinematic_labeler_from_name


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="labeled robomimic HDF5 with demo seeds (guides-pl collect + label)")
    ap.add_argument("--demos", type=int, default=2, help="the first N demos")
    ap.add_argument("--window", type=int, default=5, help="the labeler's window (guides-pl label --window)")
    ap.add_argument("--recover", action="store_true", help="the recovering oracle (ExpertOracle(recover=True))")
    args = ap.parse_args(argv)
    with h5py.File(args.data, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        names = sorted(f["data"].keys(), key=lambda s: int(s.split("_")[-1]))[: args.demos]
        labeler = existing_labeler(f, names[0])
        demos = [(int(f["data"][d].attrs["seed"]), {k: f["data"][d]["obs"][k][()] for k in LABEL_KEYS},
                  [s.decode() for s in f["data"][d]["instructions/next_action"][()]]) for d in names]
    env = make_env(env_args, camera=[])
    oracle = ExpertOracle(kinematic_labeler_from_name(labeler, window=args.window), check_restore=False,
                          recover=args.recover)
    verb = text = total = 0
    drift = 0.0
    try:
        for seed, stored, labels in demos:
            for t, obs, answer in replay_with_oracle(env, oracle, seed, len(labels)):
                drift = max(drift, max(float(np.abs(obs[k] - stored[k][t]).max()) for k in LABEL_KEYS))
                verb += action_verb(answer) == action_verb(labels[t])
                text += answer == labels[t]
                total += 1
    finally:
        env.close()
    print(f"{args.data}: labeler {labeler}{' (recovering oracle)' if args.recover else ''}; {len(demos)} demos, {total} steps: verb agreement {verb / total:.3f}, "
          f"exact text {text / total:.3f}, max replay drift {drift:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
