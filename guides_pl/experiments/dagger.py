"""DAgger-style relabelling for the Instructor: roll out a policy, label the states it visits with
the expert oracle, and write them as a labeled robomimic HDF5 (`guides-pl relabel-rollouts`).

The Instructor is trained on expert demos but queried on the states a weaker policy visits. This
tool runs a policy in robosuite — a base-policy checkpoint, or (`--entry guided --options ...`)
a GUIDES checkpoint guided by its Instructor, the states the guided policy meets at test time —
and stores, at every step, the
observation the policy acted on (with the `<camera>_image` of that same state, right side up as
collected images are) and the expert oracle's label there (`guides_pl.guidance.oracle`: the
scripted expert resumed from the live state for k steps, the env restored bitwise, labeled by the
labeler the demos were labeled with). The oracle's look-ahead restores the env, so the rollout is
the one the policy makes without labelling (tests/test_relabel_rollouts.py checks the actions).

The `instructions` group is written as `guides-pl label` writes it (condition, next_action,
parsed; attr `labeler`), so `InstructorDataModule([demos.hdf5, rollouts.hdf5])` trains on both.
Each demo records `source = "rollout"`, `checkpoint_sha256`, `success` and its episode `seed`.

    guides-pl relabel-rollouts --ckpt base.ckpt --like data/lift_labeled.hdf5 --episodes 20 \\
        --horizon 200 --camera agentview --image-size 32 --out data/lift_rollouts.hdf5
    # a DAgger round on the guided policy's states (options as an experiment's rollout_policy)
    guides-pl relabel-rollouts --ckpt guides.ckpt --entry guided --options guided.yaml ...
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.data import schema

SOURCE_ROLLOUT = "rollout"  # demo attr `source`
ATTR_SOURCE = "source"
ATTR_CHECKPOINT_SHA256 = "checkpoint_sha256"
ATTR_SUCCESS = "success"


@dataclass(frozen=True)
class RelabelConfig:
    """What to roll out and how (picklable: sent to worker processes).

    Attributes:
        checkpoint: local path of the base-policy checkpoint.
        like: a labeled HDF5 (the demos); its `instructions.attrs["labeler"]` picks the oracle's
            labeler and its `task_description` is copied (None: the default kinematic labeler).
        horizon: step limit of an episode; `terminate_on_success` stops it at success.
        camera, image_size: the `<camera>_image` (image_size, image_size, 3) stored per step.
        window: the kinematic labeler's look-ahead window (`guides-pl label --window`).
        entry, options: the policy's builder and options, as a rollout's `PolicySpec`
            ("checkpoint": the base policy; "guided": a GUIDES checkpoint with an instruction source).
    """

    checkpoint: str
    like: str | None = None
    horizon: int = 400
    camera: str = "agentview"
    image_size: int = 32
    window: int = 5
    device: str = "cpu"
    terminate_on_success: bool = True
    entry: str = "checkpoint"
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class RolloutEpisode:
    """One relabelled episode of N steps (arrays as `RobomimicWriter.add_demo` takes them)."""

    index: int
    seed: int
    success: bool = False
    actions: list[np.ndarray] = field(default_factory=list)  # N x (A,)
    obs: list[dict[str, np.ndarray]] = field(default_factory=list)  # N x {key: (D,) | (H, W, 3)}
    next_obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)  # N x (S,)
    rewards: list[float] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)  # the task check after each step
    labels: list[Any] = field(default_factory=list)  # N x ParsedInstruction (empty without labelling)
    model_file: str = ""
    env_args: dict[str, Any] = field(default_factory=dict)  # the env's, camera included
    labeler: str = ""
    time_s: float = 0.0
    oracle_time_s: float = 0.0

    @property
    def length(self) -> int:
        return len(self.actions)


class EpisodeRelabeler:
    """One env, the policy and the expert oracle; runs relabelled episodes by (index, seed).

    The policy is what a rollout worker builds from `PolicySpec(config.entry, config.checkpoint,
    config.options)` (for "checkpoint", what `guides-pl evaluate` rolls out for a base checkpoint),
    bound to the env as the worker binds it; the env is built from the checkpoint's `env_args` with
    the policy's cameras plus `config.camera`, the oracle by `build_expert_oracle` from
    `config.like`'s labeler.
    """

    def __init__(self, config: RelabelConfig) -> None:
        from guides_pl.envs.factory import make_env
        from guides_pl.evaluation.specs import PolicySpec, build_policy, env_args_from_checkpoint
        from guides_pl.guidance.oracle import build_expert_oracle

        self.config = config
        self.env_args = env_args_from_checkpoint(config.checkpoint)
        self.policy = build_policy(PolicySpec(entry=config.entry, checkpoint=config.checkpoint,
                                              options={"device": config.device, **config.options}))
        policy_cameras = tuple(getattr(self.policy, "cameras", ()) or ())
        reads_images = policy_cameras or tuple(getattr(self.policy, "lazy_cameras", ()) or ())
        if reads_images and int(getattr(self.policy, "image_size", config.image_size)) != config.image_size:
            raise ValueError(f"{config.checkpoint}: the policy reads {self.policy.image_size}px images, "
                             f"--image-size is {config.image_size} (one env renders one size)")
        cameras = list(dict.fromkeys([*policy_cameras, config.camera]))
        self.env = make_env(self.env_args, camera=cameras, image_size=config.image_size)
        self.oracle = build_expert_oracle({"window": config.window}, schema.KEY_NEXT_ACTION, config.like)
        self.oracle.bind_env(self.env)
        bind = getattr(self.policy, "bind_env", None)
        if bind is not None:  # a guided policy renders its Instructor's camera through the env
            bind(self.env)
        self.labeler_name: str = self.oracle.labeler.name

    def run(self, index: int, seed: int, label: bool = True) -> RolloutEpisode:
        """Episode `index` from `seed`; with `label`, the oracle labels every step (same rollout)."""
        from guides_pl.evaluation.worker import seed_everything

        cfg = self.config
        ep = RolloutEpisode(index=index, seed=seed, env_args=self.env.env_args, labeler=self.labeler_name)
        start = time.perf_counter()
        seed_everything(seed)
        obs = self.env.reset(seed=seed)
        self.policy.reset()
        start_episode = getattr(self.policy, "start_episode", None)  # as the rollout worker calls it
        if start_episode is not None and (state := start_episode(index, seed)) is not None:
            obs = self.env.reset_to(state)
        ep.model_file = self.env.get_model_xml()
        self.oracle.reset()
        self.oracle.start_episode(index, seed)  # the episode's expert style, as a rollout's oracle draws it
        for t in range(cfg.horizon):
            state = self.env.get_state()
            if label:
                self.oracle.observe(obs)
                try:
                    ep.labels.append(self.oracle.label())  # look-ahead, then the env is restored
                except Exception as err:
                    raise RuntimeError(f"relabel: episode {index} (seed {seed}) step {t}: expert oracle "
                                       f"failed: {err}") from err
            action = np.asarray(self.policy(obs), dtype=np.float64).reshape(-1)
            if not np.all(np.isfinite(action)):
                raise ValueError(f"relabel: episode {index} (seed {seed}) step {t}: non-finite action {action}")
            next_obs, reward, _, info = self.env.step(action)
            ep.obs.append(obs)
            ep.states.append(state)
            ep.actions.append(action)
            ep.rewards.append(float(reward))
            ep.successes.append(bool(info.get("success", False)))
            ep.next_obs.append(next_obs)
            obs = next_obs
            if info.get("success", False):
                ep.success = True
                if cfg.terminate_on_success:
                    break
        ep.oracle_time_s = self.oracle.time_s
        ep.time_s = time.perf_counter() - start
        return ep

    def close(self) -> None:
        self.env.close()


def _stack(frames: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.stack([f[k] for f in frames]) for k in frames[0]}


def demo_arrays(ep: RolloutEpisode, checkpoint_sha256: str) -> dict[str, Any]:
    """`RobomimicWriter.add_demo` keyword arguments of an episode: labels under `instructions/`
    exactly as `guides-pl label` writes them (unparsed steps as "" with parsed False)."""
    if len(ep.labels) != ep.length:
        raise ValueError(f"relabel: episode {ep.index} has {len(ep.labels)} labels for {ep.length} steps")
    ig = schema.INSTRUCTIONS_GROUP
    dones = np.array(ep.successes, dtype=np.int64)  # robomimic's done_mode=2, as collected demos
    dones[-1] = 1
    return {
        "actions": np.stack(ep.actions), "obs": _stack(ep.obs), "next_obs": _stack(ep.next_obs),
        "states": np.stack(ep.states), "rewards": np.asarray(ep.rewards, dtype=np.float64), "dones": dones,
        "model_file": ep.model_file,
        "extra": {
            f"{ig}/{schema.KEY_CONDITION}": np.array([s.condition if s.parsed else "" for s in ep.labels], dtype=str),
            f"{ig}/{schema.KEY_NEXT_ACTION}": np.array([s.next_action if s.parsed else "" for s in ep.labels],
                                                       dtype=str),
            f"{ig}/{schema.KEY_PARSED}": np.array([s.parsed for s in ep.labels], dtype=bool),
        },
        "attrs": {ATTR_SOURCE: SOURCE_ROLLOUT, ATTR_CHECKPOINT_SHA256: checkpoint_sha256,
                  ATTR_SUCCESS: bool(ep.success), schema.ATTR_EPISODE_SEED: int(ep.seed)},
        "group_attrs": {ig: {schema.ATTR_LABELER: ep.labeler}},
    }


# -- worker processes: one EpisodeRelabeler each, built on first use ------------------------------
_WORKER: EpisodeRelabeler | None = None


def _worker_init(config: RelabelConfig, mujoco_gl: str) -> None:
    from guides_pl.evaluation.worker import configure_process

    global _WORKER
    sys.stdout = sys.stderr  # library chatter stays off the parent's stdout
    configure_process(mujoco_gl)
    _WORKER = EpisodeRelabeler(config)


def _worker_run(index: int, seed: int) -> RolloutEpisode:
    assert _WORKER is not None, "relabel worker used before its initializer ran"
    return _WORKER.run(index, seed)


def iter_episodes(config: RelabelConfig, episodes: int, seed: int, workers: int = 1) -> Iterator[RolloutEpisode]:
    """Episodes 0..episodes-1 in index order, episode i from seed + i
    (the result does not depend on `workers`: each episode is reseeded from its own seed)."""
    if workers <= 1:
        relabeler = EpisodeRelabeler(config)
        try:
            for i in range(episodes):
                yield relabeler.run(i, seed + i)
        finally:
            relabeler.close()
        return
    gl = os.environ.get("MUJOCO_GL") or "egl"
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_worker_init, initargs=(config, gl)) as pool:
        futures = [pool.submit(_worker_run, i, seed + i) for i in range(episodes)]
        for fut in futures:
            yield fut.result()


def _task_description(config: RelabelConfig, env_name: str) -> str:
    if config.like:
        import h5py

        from guides_pl.instructor.demo_io import env_name_and_task

        with h5py.File(config.like, "r") as f:
            return env_name_and_task(f)[1]
    from guides_pl.data.tasks import task_description

    return task_description(env_name)


def relabel_rollouts(config: RelabelConfig, out: str | Path, episodes: int, seed: int = 0, workers: int = 1,
                     valid_fraction: float = 0.1, progress: bool = True) -> dict[str, Any]:
    """Roll out `config.checkpoint` for `episodes` episodes and write them, labelled, to `out`
    (atomically: the file appears only once every episode is written).

    Returns a summary: episodes, steps, successes, seconds per step (total and in the oracle)."""
    from dataclasses import asdict

    from guides_pl.data.hdf5_writer import RobomimicWriter
    from guides_pl.evaluation.specs import env_args_from_checkpoint
    from guides_pl.zoo.download import sha256_of

    if episodes < 1 or config.horizon < 1:
        raise ValueError(f"relabel: --episodes and --horizon must be >= 1 (got {episodes}, {config.horizon})")
    sha = sha256_of(Path(config.checkpoint))
    task = _task_description(config, env_args_from_checkpoint(config.checkpoint)["env_name"])
    summary: dict[str, Any] = {"episodes": 0, "steps": 0, "successes": 0, "time_s": 0.0, "oracle_time_s": 0.0}
    with contextlib.ExitStack() as stack:
        writer: RobomimicWriter | None = None
        for ep in iter_episodes(config, episodes, seed, workers):
            if writer is None:  # the file's env_args are the rollouts' (camera included), as collect's
                writer = stack.enter_context(RobomimicWriter(
                    out, ep.env_args, task,
                    attrs={schema.ATTR_COLLECTOR: f"rollout:{Path(config.checkpoint).name}",
                           ATTR_CHECKPOINT_SHA256: sha, "relabel_config": json.dumps(asdict(config))}))
            writer.add_demo(**demo_arrays(ep, sha))
            summary["episodes"] += 1
            summary["steps"] += ep.length
            summary["successes"] += int(ep.success)
            summary["time_s"] += ep.time_s
            summary["oracle_time_s"] += ep.oracle_time_s
            if progress:
                print(f"  episode {ep.index + 1}/{episodes} seed {ep.seed}: "
                      f"{'success' if ep.success else 'failure'} in {ep.length} steps "
                      f"({ep.time_s / ep.length * 1e3:.0f} ms/step, oracle {ep.oracle_time_s / ep.length * 1e3:.0f})",
                      file=sys.stderr, flush=True)
        assert writer is not None
        writer.close(valid_fraction=valid_fraction, split_seed=seed)
    summary["s_per_step"] = summary["time_s"] / max(1, summary["steps"])
    summary["oracle_s_per_step"] = summary["oracle_time_s"] / max(1, summary["steps"])
    return summary


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guides-pl relabel-rollouts", description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="policy checkpoint path or zoo:NAME (base, or GUIDES with --entry guided)")
    p.add_argument("--entry", default="checkpoint",
                   help="the policy's builder, as a rollout's PolicySpec: checkpoint (a base policy), guided, "
                        "reflective, or module:function")
    p.add_argument("--options", metavar="JSON|FILE",
                   help="the builder's options: inline JSON or a .json/.yaml file (for guided: an experiment's "
                        "rollout_policy mapping: source, instructor, tau_sim, ...)")
    p.add_argument("--like", metavar="HDF5", help="the labeled demos: the oracle uses their labeler and task text")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    p.add_argument("--horizon", type=int, default=400)
    p.add_argument("--camera", default="agentview")
    p.add_argument("--image-size", type=int, default=32)
    p.add_argument("--window", type=int, default=5, help="the labeler's look-ahead window (guides-pl label --window)")
    p.add_argument("--no-terminate-on-success", action="store_true", help="run every episode to --horizon")
    p.add_argument("--valid-fraction", type=float, default=0.1, help="demos put in mask/valid")
    p.add_argument("--workers", type=int, default=1,
                   help="processes rolling out in parallel (at most one per episode and per usable core)")
    p.add_argument("--force-workers", action="store_true", help="start --workers processes even beyond those caps")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", required=True, help="the HDF5 to write")
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from guides_pl.policies.checkpoint_io import local_checkpoint

    try:
        ckpt = str(local_checkpoint(args.ckpt))
    except FileNotFoundError as err:
        print(f"guides-pl relabel-rollouts: {err}", file=sys.stderr)
        return 2
    if args.like and not Path(args.like).is_file():
        print(f"guides-pl relabel-rollouts: --like {args.like}: no such file", file=sys.stderr)
        return 2
    from guides_pl.envs.collect_cli import IMAGE_SIZE_RANGE, cap_workers

    lo, hi = IMAGE_SIZE_RANGE
    for ok, msg in ((args.episodes >= 1, f"--episodes {args.episodes}: must be >= 1"),
                    (args.horizon >= 1, f"--horizon {args.horizon}: must be >= 1"),
                    (lo <= args.image_size <= hi, f"--image-size {args.image_size}: must be between {lo} and {hi} pixels"),
                    (args.workers >= 1, f"--workers {args.workers}: must be >= 1"),
                    (args.window >= 1, f"--window {args.window}: must be >= 1"),
                    (0.0 <= args.valid_fraction < 1.0, f"--valid-fraction {args.valid_fraction}: must be in [0, 1)")):
        if not ok:
            print(f"guides-pl relabel-rollouts: {msg}", file=sys.stderr)
            return 2
    args.workers, note = cap_workers(args.workers, args.episodes, args.force_workers)
    if note:
        print(f"guides-pl relabel-rollouts: {note.replace(' to collect', '')}", file=sys.stderr)
    try:
        from guides_pl.experiments.diagnostics.entries import experiment_entry
        from guides_pl.experiments.policy_options import check_entry, check_options, read_options

        options = read_options(args.options)
        builder = check_entry(args.entry)  # an unknown builder fails here, not in a worker
        check_options(args.entry, builder, options, where=f"--options {args.options}" if args.options else "--options")
    except (ValueError, ImportError) as err:
        print(f"guides-pl relabel-rollouts: {err}", file=sys.stderr)
        return 2
    config = RelabelConfig(checkpoint=ckpt, like=args.like, horizon=args.horizon, camera=args.camera,
                           image_size=args.image_size, window=args.window, device=args.device,
                           terminate_on_success=not args.no_terminate_on_success, entry=experiment_entry(args.entry),
                           options=options)
    with contextlib.redirect_stdout(sys.stderr):
        s = relabel_rollouts(config, args.out, args.episodes, seed=args.seed, workers=args.workers,
                             valid_fraction=args.valid_fraction, progress=not args.quiet)
    print(f"{args.out}: {s['episodes']} episodes, {s['steps']} steps, {s['successes']} successes; "
          f"{s['s_per_step'] * 1e3:.1f} ms/step ({s['oracle_s_per_step'] * 1e3:.1f} in the expert oracle)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
