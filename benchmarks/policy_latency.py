"""Per-action latency of a BC-Transformer: ours vs robomimic's `RolloutPolicy`, same `.pth`, one run.

The checkpoint is written by robomimic 0.3.0's own code (`robomimic_peer`: the `bc` config with
the Transformer-GMM enabled, `algo_factory`, `TrainUtils.save_model`); size from
`--preset` (default "full": embed 512, 6 layers, 8 heads, context 10, 19M parameters). Both sides
then step through the same recorded observations of one demo (the env's full obs dicts, as a
robosuite env returns them), batch 1, on CPU with the rollout workers' 1 torch thread:

* robomimic: `FileUtils.policy_from_checkpoint` → `RolloutPolicy`, fed by its own
  `FrameStackWrapper` (around a replay env) as its `run_rollout` is: per step, the wrapper
  stacks the last `context` frames and `RolloutPolicy(ob)` returns the action;
* ours: `evaluation.rollout_policy.from_checkpoint` (`load_policy_module` on the same `.pth` →
  `GuidablePolicyRollout`), called with the raw obs dict, as our workers do.

Env time is excluded from both. The two (and ours with `fast=False`: no window cache, full-window
`act`) are interleaved action by action, so machine load hits them alike; ms per action is the
median over rounds. Before timing, ours and robomimic's are checked to return the same actions
under the same torch seed.

    python benchmarks/policy_latency.py --data data/lift.hdf5 [--profile]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
from result_line import report  # noqa: E402

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
PRESETS = {
    "cpu": dict(context_length=10, embed_dim=64, num_layers=2, num_heads=4),
    "full": dict(context_length=10, embed_dim=512, num_layers=6, num_heads=8),
}


def write_robomimic_checkpoint(data: Path, model_cfg: dict[str, Any], out: Path) -> Path:
    """A BC-Transformer-GMM `.pth` saved by robomimic's `TrainUtils.save_model` (untrained weights:
    latency does not depend on their values)."""
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.train_utils as TrainUtils
    from robomimic_peer import bc_transformer_config, make_algo

    config = bc_transformer_config(data, model_cfg, batch_size=100, low_dim=LOW_DIM)
    model = make_algo(config)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=str(data), all_obs_keys=config.all_obs_keys)
    env_meta = FileUtils.get_env_metadata_from_dataset(dataset_path=str(data))
    TrainUtils.save_model(model=model, config=config, env_meta=env_meta, shape_meta=shape_meta, ckpt_path=str(out))
    return out


def demo_obs(data: Path, demo: str = "demo_0") -> list[dict[str, np.ndarray]]:
    """The env's obs dicts of one demo, every key the file stores (float64 like robosuite's)."""
    import h5py

    with h5py.File(data, "r") as f:
        g = f[f"data/{demo}/obs"]
        arrays = {k: np.asarray(g[k]) for k in g}
    n = len(next(iter(arrays.values())))
    return [{k: v[i].astype(np.float64) for k, v in arrays.items()} for i in range(n)]


class ReplayEnv:
    """The minimum of robomimic's `EnvBase` that `FrameStackWrapper` calls: replays obs dicts
    (registered as a virtual `EnvBase` subclass in `_frame_stack`, the wrapper checks isinstance)."""

    def __init__(self, frames: list[dict[str, np.ndarray]], action_dim: int) -> None:
        self.frames, self.action_dimension, self.i = frames, action_dim, 0

    def reset(self) -> dict[str, np.ndarray]:
        self.i = 0
        return dict(self.frames[0])

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, dict]:
        self.i = (self.i + 1) % len(self.frames)
        return dict(self.frames[self.i]), 0.0, False, {}


def _frame_stack(frames: list[dict[str, np.ndarray]], context: int) -> Any:
    """robomimic's `FrameStackWrapper(num_frames=context)` around a `ReplayEnv` of `frames`."""
    from robomimic.envs.env_base import EnvBase
    from robomimic.envs.wrappers import FrameStackWrapper

    EnvBase.register(ReplayEnv)
    return FrameStackWrapper(ReplayEnv(frames, 7), num_frames=context)


def time_interleaved(ckpt: Path, frames: list[dict[str, np.ndarray]], steps: int, context: int) -> dict[str, float]:
    """ms per action of robomimic's rollout loop (FrameStackWrapper + RolloutPolicy), ours, and ours
    without the rollout speed-ups (`fast=False`), interleaved action by action (load hits all alike).
    The wrapper's frame stacking is robomimic's per-step work: it counts; env time does not."""
    import robomimic.utils.file_utils as FileUtils
    import torch

    from guides_pl.evaluation.rollout_policy import from_checkpoint
    from guides_pl.policies.checkpoint import load_policy_module
    from guides_pl.policies.rollout import GuidablePolicyRollout

    theirs, _ = FileUtils.policy_from_checkpoint(ckpt_path=str(ckpt), device=torch.device("cpu"))
    env = _frame_stack(frames, context)
    ours = from_checkpoint(str(ckpt))
    module = load_policy_module(str(ckpt))
    plain = GuidablePolicyRollout(module.policy, module.shape_meta["obs"], fast=False)
    theirs.start_episode()
    ours.reset()
    plain.reset()
    ob = env.reset()
    total = {"robomimic": 0.0, "ours": 0.0, "ours, fast=False": 0.0}
    for i in range(steps):
        t0 = time.perf_counter()
        action = theirs(ob=ob)
        ob, _, _, _ = env.step(action)
        t1 = time.perf_counter()
        ours(dict(frames[(i + 1) % len(frames)]))
        t2 = time.perf_counter()
        plain(dict(frames[(i + 1) % len(frames)]))
        t3 = time.perf_counter()
        total["robomimic"] += t1 - t0
        total["ours"] += t2 - t1
        total["ours, fast=False"] += t3 - t2
    return {k: 1e3 * v / steps for k, v in total.items()}


def check_same_actions(ckpt: Path, frames: list[dict[str, np.ndarray]], context: int, n: int = 12) -> float:
    """Max |a_ours - a_robomimic| over the first `n` steps of an episode, same torch seed per step."""
    import robomimic.utils.file_utils as FileUtils
    import torch

    from guides_pl.evaluation.rollout_policy import from_checkpoint

    theirs, _ = FileUtils.policy_from_checkpoint(ckpt_path=str(ckpt), device=torch.device("cpu"))
    ours = from_checkpoint(str(ckpt))
    env = _frame_stack(frames, context)
    theirs.start_episode()
    ours.reset()
    ob, worst = env.reset(), 0.0
    for i in range(n):
        torch.manual_seed(i)
        a_rm = theirs(ob=ob)
        torch.manual_seed(i)
        a_ours = ours(dict(frames[i]))
        worst = max(worst, float(np.abs(a_rm - a_ours).max()))
        ob, _, _, _ = env.step(a_rm)
    return worst


def profile_ours(ckpt: Path, frames: list[dict[str, np.ndarray]], steps: int = 50) -> None:
    """torch.profiler table of `steps` steps of our rollout policy (after a warm-up)."""
    from torch.profiler import ProfilerActivity, profile

    from guides_pl.evaluation.rollout_policy import from_checkpoint

    policy = from_checkpoint(str(ckpt))
    policy.reset()
    for i in range(20):
        policy(dict(frames[i]))
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(steps):
            policy(dict(frames[(20 + i) % len(frames)]))
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, help="robomimic HDF5 (low-dim Lift); default: collect 1 demo")
    p.add_argument("--preset", choices=sorted(PRESETS), default="full")
    p.add_argument("--steps", type=int, default=200, help="timed actions per round")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch threads (rollout workers use 1)")
    p.add_argument("--profile", action="store_true", help="print a torch.profiler table of our step")
    p.add_argument("--quick", action="store_true", help="50 steps, 2 rounds")
    args = p.parse_args(argv)
    if args.quick:
        args.steps, args.rounds = 50, 2

    import torch

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            from guides_pl.envs.collect import collect

            data = collect(task="Lift", n_episodes=1, out_path=Path(tmp) / "lift.hdf5", seed=0, workers=1,
                           progress=False)
        cfg = PRESETS[args.preset]
        ckpt = write_robomimic_checkpoint(data, cfg, Path(tmp) / "model_epoch_1.pth")
        frames = demo_obs(data)
        diff = check_same_actions(ckpt, frames, cfg["context_length"])
        if args.profile:
            profile_ours(ckpt, frames)
        runs = [time_interleaved(ckpt, frames, args.steps, cfg["context_length"]) for _ in range(args.rounds)]
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    o, t = med["ours"], med["robomimic"]
    print(f"\nBC-Transformer ms per action, preset {args.preset} {cfg}, batch 1, {args.steps} actions x "
          f"{args.rounds} rounds (interleaved), torch threads {torch.get_num_threads()}, load average "
          f"{os.getloadavg()[0]:.1f}; max |a_ours - a_robomimic| = {diff:.1e}")
    print("| rollout policy | ms/action (median) | rounds |\n|---|---|---|")
    names = {"ours": "guides-pl GuidablePolicyRollout", "ours, fast=False": "guides-pl, fast=False (no cache, full act)",
             "robomimic": "robomimic RolloutPolicy + FrameStackWrapper"}
    for k, name in names.items():
        print(f"| {name} | {med[k]:.2f} | {', '.join(f'{r[k]:.2f}' for r in runs)} |")
    print(f"ratio ours/robomimic: {o / t:.2f}x (goal <= 0.7x); fast=False/robomimic: {med['ours, fast=False'] / t:.2f}x")
    report(f"ms per action, BC-T {args.preset}, batch 1", f"{o:.2f} ms", f"robomimic RolloutPolicy {t:.2f} ms",
           o / t, "<= 0.7x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
