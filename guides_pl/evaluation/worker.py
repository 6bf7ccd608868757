"""One rollout worker: the episode loop and the subprocess main that serves episode requests.

`EpisodeRunner` owns one env and one rollout policy and runs episodes by index; it is used
in-process (`n_workers=0`) and inside each worker subprocess (`worker_main`). Every source of
randomness is reseeded from the episode's seed before the episode, so an episode's outcome
depends on (policy, env_args, seed) only, not on which worker ran it or what ran before.

Failures inside an episode (a policy exception, non-finite actions, an env exception) end that
episode with a recorded reason; the env is rebuilt for the next one. A policy or env that cannot
be built at all marks the episode `config_error` (the parent stops the run on it). Failures that kill the
process are the parent's business (`guides_pl.evaluation.rollout`).
"""

from __future__ import annotations

import os
import random
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from guides_pl.atomic import atomic_output
from guides_pl.evaluation import results as R
from guides_pl.evaluation.results import EpisodeResult
from guides_pl.evaluation.specs import PolicySpec, build_policy


@dataclass(frozen=True)
class EpisodeOptions:
    """How each episode runs (picklable; sent to workers once)."""

    horizon: int = 400
    terminate_on_success: bool = True
    video_dir: str | None = None
    video_camera: str = "agentview"
    video_size: int = 128
    video_fps: int = 20


def _error(kind: str, err: BaseException) -> str:
    return f"{kind}: {type(err).__name__}: {str(err)[:300]}"


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch RNGs (policy sampling, e.g. diffusion noise)."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def write_video(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """Write (H, W, 3) uint8 frames to an H.264 mp4 through imageio-ffmpeg (temp file, then rename)."""
    import imageio.v2 as imageio

    from guides_pl.extras import require

    require("imageio_ffmpeg")  # imageio's mp4 writer; an extra, named when missing

    with atomic_output(path, suffix=".mp4") as tmp:
        # macro_block_size=1 keeps odd sizes as they are instead of resizing with a warning.
        imageio.mimwrite(tmp, frames, fps=fps, codec="libx264", macro_block_size=1, quality=7)
    return path


class EpisodeRunner:
    """Runs episodes of one policy in one env (both built lazily, rebuilt after failures).

    Args:
        spec: rebuilds the rollout policy.
        env_args: robomimic env_args of the task.
        options: horizon, success termination, video settings.
        worker: id recorded in each result.
    """

    def __init__(self, spec: PolicySpec, env_args: dict[str, Any], options: EpisodeOptions, worker: int = -1) -> None:
        self.spec = spec
        self.env_args = env_args
        self.options = options
        self.worker = worker
        self.policy: Any = None
        self.policy_error: str | None = None
        self.env: Any = None
        self.env_error: str | None = None

    def _ensure_policy(self) -> None:
        if self.policy is None and self.policy_error is None:
            try:
                self.policy = build_policy(self.spec)
            except Exception as err:  # noqa: BLE001 - reported per episode, the run goes on
                self.policy_error = _error(R.REASON_POLICY_ERROR, err)
                if os.environ.get("GUIDES_PL_DEBUG", "").lower() not in ("", "0", "false", "no"):
                    traceback.print_exc()  # the reason carries the one line; GUIDES_PL_DEBUG=1 shows where

    def _ensure_env(self) -> None:
        if self.env is not None:
            return
        from guides_pl.envs.factory import make_env

        cameras = tuple(getattr(self.policy, "cameras", ()) or ())
        try:
            # exactly the cameras the policy reads at every step: an image dataset's cameras are not
            # rendered every step for a low-dim policy (rendering dominates CPU rollouts); its
            # `lazy_cameras` it renders itself through `bind_env`, on the steps it needs them
            self.env = make_env(self.env_args, camera=list(cameras),
                                image_size=int(getattr(self.policy, "image_size", 84)))
            self.env_error = None
        except Exception as err:  # noqa: BLE001 - unknown env name, bad kwargs: this episode fails
            self.env_error = _error(R.REASON_ENV_ERROR, err)

    def _drop_env(self) -> None:
        try:
            if self.env is not None:
                self.env.close()
        except Exception:  # noqa: BLE001 - a broken env may not close cleanly
            pass
        self.env = None

    def prepare(self) -> None:
        """Build policy and env now (workers do this before reporting ready)."""
        self._ensure_policy()
        if self.policy is not None:
            self._ensure_env()

    def run(self, index: int, seed: int, record_video: bool = False) -> EpisodeResult:
        res = EpisodeResult(index=index, seed=seed, worker=self.worker)
        start = time.perf_counter()
        try:
            self._run(res, record_video)
        finally:
            res.time_total_s = time.perf_counter() - start
        return res

    def _run(self, res: EpisodeResult, record_video: bool) -> None:
        opts = self.options
        self._ensure_policy()
        if self.policy is None:
            res.reason, res.config_error = self.policy_error or R.REASON_POLICY_ERROR, True
            return
        self._ensure_env()
        if self.env is None:
            res.reason, res.config_error = self.env_error or R.REASON_ENV_ERROR, True
            return
        env, policy = self.env, self.policy
        seed_everything(res.seed)
        try:
            bind_env = getattr(policy, "bind_env", None)
            if bind_env is not None:  # e.g. the expert oracle looks ahead in the live env
                bind_env(env)
            obs = env.reset(seed=res.seed)
            policy.reset()
            start_episode = getattr(policy, "start_episode", None)
            state = start_episode(res.index, res.seed) if start_episode is not None else None
            if state is not None:
                obs = env.reset_to(state)
        except Exception as err:  # noqa: BLE001
            res.reason = _error(R.REASON_ENV_ERROR, err)
            self._drop_env()
            return

        frames: list[np.ndarray] = []
        render = lambda: env.render(opts.video_camera, opts.video_size, opts.video_size)  # noqa: E731
        video_error: str | None = None
        if record_video:
            try:
                frames.append(render())
            except Exception as err:  # noqa: BLE001 - a missing camera must not fail the episode
                video_error = _error("video_error", err)
        reason = R.REASON_HORIZON
        t_policy = t_env = 0.0
        for t in range(opts.horizon):
            t0 = time.perf_counter()
            try:
                action = np.asarray(policy(obs), dtype=np.float64).reshape(-1)
            except Exception as err:  # noqa: BLE001
                reason = _error(R.REASON_POLICY_ERROR, err)
                break
            t1 = time.perf_counter()
            t_policy += t1 - t0
            if not np.all(np.isfinite(action)):
                reason = f"{R.REASON_NAN_ACTION}: non-finite action at step {t}"
                break
            try:
                obs, reward, done, info = env.step(action)
            except Exception as err:  # noqa: BLE001 - e.g. MuJoCo instability
                reason = _error(R.REASON_ENV_ERROR, err)
                self._drop_env()
                break
            t_env += time.perf_counter() - t1
            res.length = t + 1
            res.episode_return += float(reward)
            if record_video and video_error is None:
                try:
                    frames.append(render())
                except Exception as err:  # noqa: BLE001
                    video_error = _error("video_error", err)
            if info.get("success", False):
                res.success = True
                if opts.terminate_on_success:
                    reason = R.REASON_SUCCESS
                    break
            if done:
                reason = R.REASON_DONE
                break
        res.reason = R.REASON_SUCCESS if res.success and reason == R.REASON_HORIZON else reason
        res.time_env_s = t_env
        res.time_policy_s = t_policy
        stats_fn = getattr(policy, "episode_stats", None)
        if stats_fn is not None:
            stats = {k: float(v) for k, v in (stats_fn() or {}).items()}
            res.time_instructor_s = stats.get("instructor_time_s", 0.0)
            # a shadow expert oracle's look-ahead is neither the policy's time nor the source's;
            # a lazily rendered camera is the env's time, as an eagerly rendered one is
            lazy_render = stats.get("lazy_render_time_s", 0.0)
            res.time_env_s += lazy_render
            res.time_policy_s = max(0.0, t_policy - res.time_instructor_s - stats.get("oracle_time_s", 0.0) - lazy_render)
            res.guidance = stats or None
        steps_fn = getattr(policy, "episode_steps", None)
        if steps_fn is not None:  # per step: instruction given, expert-oracle label, agreement
            res.steps = steps_fn()
        end_episode = getattr(policy, "end_episode", None)
        if end_episode is not None:  # e.g. the Reflector keeps the pairs of successful episodes
            try:
                end_episode(res.success)
            except Exception as err:  # noqa: BLE001 - the episode's outcome stands
                print(f"[rollout worker {self.worker}] episode {res.index}: end_episode failed: {err}", flush=True)
        if record_video and frames and opts.video_dir:
            try:
                res.video = str(write_video(frames, Path(opts.video_dir) / f"episode_{res.index:04d}.mp4", opts.video_fps))
            except Exception as err:  # noqa: BLE001
                video_error = _error("video_error", err)
        if video_error:
            print(f"[rollout worker {self.worker}] episode {res.index}: {video_error}", flush=True)

    def close(self) -> None:
        self._drop_env()


def configure_process(mujoco_gl: str) -> None:
    """Per-process setup, before anything renders: headless GL backend, torch first (importing
    triton after an EGL context exists segfaults, stack-facts.md), one intra-op thread."""
    os.environ["MUJOCO_GL"] = mujoco_gl
    if mujoco_gl in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", mujoco_gl)
    import torch

    torch.set_num_threads(1)
    try:
        import torchvision  # noqa: F401 - pulls in triton on CUDA builds; must precede EGL
    except Exception:  # noqa: BLE001
        pass


def worker_main(worker: int, conn: Any, spec: PolicySpec, env_args: dict[str, Any],
                options: EpisodeOptions, mujoco_gl: str) -> None:
    """Subprocess entry: build, report ready, then run each `(index, seed, video)` received.

    Messages to the parent: ("ready", pid), ("result", EpisodeResult dict). `None` received
    (or the parent's end of the pipe closing) ends the loop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    sys.stdout = sys.stderr  # library chatter must not mix into the parent's stdout (the table)
    configure_process(mujoco_gl)
    runner = EpisodeRunner(spec, env_args, options, worker=worker)
    runner.prepare()
    conn.send(("ready", os.getpid()))
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break
            if msg is None:
                break
            index, seed, video = msg
            conn.send(("result", runner.run(index, seed, video).to_dict()))
    finally:
        runner.close()
        conn.close()
