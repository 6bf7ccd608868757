"""`guides-pl render`: camera images for an HDF5 from its demos' simulator states.

What robomimic's `dataset_states_to_obs.py` does for images: the env the file's `env_args`
describe is built with the requested cameras; each demo is reset to its first state (with its
`model_file`, so the scene is the recorded one) and then to each `states[t]`, and robosuite's
camera observables give `obs/<camera>_image` (N, H, W, 3) uint8, flipped right side up as
robomimic flips them. Unlike robomimic, the kinematics are those a live `env.step` leaves (one
physics substep behind the stored state, see `_as_a_step_leaves_it`), so the images are those
collection with the camera recorded, and those the env gives at rollout time. `next_obs` is `obs` shifted by one step; its last frame comes from playing
the demo's last action from its last state, as robomimic does. The env's kwargs in `env_args`
gain the cameras, as a file collected with them has. A low-dim dataset can then train an
Instructor.

    guides-pl render --data lift_lowdim.hdf5 --cameras agentview --image-size 84 [--out lift_img.hdf5]

The output is written through a temp file and renamed (without `--out`, the file is replaced
the same way); a camera key already present at the requested size is left alone (`--force`
renders it again).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from guides_pl.atomic import atomic_output
from guides_pl.data import schema
from guides_pl.data.validate import DatasetError, open_readonly, read_file_meta

__all__ = ["CameraError", "render_demo", "render_file"]

WARMUP_STEPS = 10  # steps replayed before the last action (controller state), see render_demo
ATTR_RENDERED = "rendered_from_states"  # data attr: JSON {"cameras": [...], "image_size": S}


class CameraError(ValueError):
    """A camera the file's env does not have."""


def _image_key(camera: str) -> str:
    return f"{camera}{schema.IMAGE_SUFFIX}"


def render_demo(env: Any, states: np.ndarray, actions: np.ndarray, model_xml: str | None,
                cameras: Sequence[str]) -> dict[str, np.ndarray]:
    """{camera: frames (N + 1, H, W, 3) uint8} of one demo: frame t is the scene at `states[t]`
    (N, S), frame N the scene after `actions[-1]` (A,) from `states[-1]` (its `next_obs`).

    `env` is a `RobosuiteEnv` built with `cameras` as its camera observations."""
    n = states.shape[0]
    first: dict[str, Any] = {"states": states[0]}
    if model_xml:
        first["model"] = model_xml
    obs = env.reset_to(first)
    frames = {c: np.empty((n + 1, *obs[_image_key(c)].shape), dtype=np.uint8) for c in cameras}
    for t in range(1, n + 1):
        for c in cameras:
            frames[c][t - 1] = obs[_image_key(c)]
        if t < n:
            obs = _as_a_step_leaves_it(env, states[t])
    # the controllers and the gripper's command ramp carry state from step to step that `states`
    # do not hold: replay the last few steps, each from its recorded state, before the final one
    for t in range(max(0, n - 1 - WARMUP_STEPS), n):
        if t:
            _as_a_step_leaves_it(env, states[t], observe=False)
        else:
            env.reset_to(states[0])
        obs, _, _, _ = env.step(actions[t])
    for c in cameras:
        frames[c][n] = obs[_image_key(c)]
    return frames


def _as_a_step_leaves_it(env: Any, state: np.ndarray, observe: bool = True) -> dict[str, np.ndarray] | None:
    """Set the flattened `state` (S,) as `env.step` leaves it, and return its observation (with
    `observe`); for frames 1..N-1 (frame 0 comes from a reset, which ends in a full forward pass).

    MuJoCo's `mj_step` computes the kinematics (body, geom and camera poses: what the renderer
    draws) *before* it integrates `qpos`, so the images a step returns show the scene one physics
    substep before the state it leaves (about 0.3 mm of a moving arm; 4% of 32x32 pixels differed).
    A state holds qpos and qvel after the step; the kinematics are computed where the integration
    `qpos += dt * qvel` (Euler and implicitfast alike) started, and qpos is put back. The
    controllers read those poses too, so the last step is replayed from such a state."""
    import mujoco

    sim = env.env.sim
    sim.set_state_from_flattened(np.asarray(state, dtype=np.float64))
    m, d = sim.model._model, sim.data._data
    after = d.qpos.copy()
    before = after.copy()
    if m.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:  # RK4 mixes its stages: no single undo
        mujoco.mj_integratePos(m, before, d.qvel, -m.opt.timestep)
    d.qpos[:] = before
    mujoco.mj_forward(m, d)
    d.qpos[:] = after  # the state itself stays the stored one; only the derived poses lag
    return env.get_observation() if observe else None


def _read_demo(f: h5py.File, path: Path, demo: str) -> tuple[np.ndarray, np.ndarray, str | None]:
    grp = f[schema.DATA_GROUP][demo]
    for key in (schema.KEY_STATES, schema.KEY_ACTIONS):
        ds = grp.get(key)
        if not isinstance(ds, h5py.Dataset) or ds.ndim != 2 or ds.shape[0] == 0:
            raise DatasetError(f"needs a non-empty (N, D) dataset {key!r} to render from", file=path, demo=demo, key=key)
    states, actions = grp[schema.KEY_STATES][()], grp[schema.KEY_ACTIONS][()]
    if actions.shape[0] != states.shape[0]:
        raise DatasetError(f"{states.shape[0]} states but {actions.shape[0]} actions", file=path, demo=demo,
                           key=schema.KEY_ACTIONS)
    model = grp.attrs.get(schema.ATTR_MODEL_FILE)
    return states, actions, (model.decode() if isinstance(model, bytes) else model) or None


def _has_images(grp: h5py.Group, key: str, n: int, size: int) -> bool:
    return all(isinstance(grp.get(f"{g}/{key}"), h5py.Dataset) and grp[f"{g}/{key}"].shape == (n, size, size, 3)
               for g in (schema.KEY_OBS, schema.KEY_NEXT_OBS))


def _with_cameras(env_args: dict[str, Any], cameras: Sequence[str], size: int) -> dict[str, Any]:
    """`env_args` as a file collected with these cameras records them."""
    out = json.loads(json.dumps(env_args))
    kwargs = out.setdefault(schema.ENV_KWARGS, {})
    had = kwargs.get("camera_names") if kwargs.get("use_camera_obs") else None
    had = [had] if isinstance(had, str) else list(had or [])
    names = list(dict.fromkeys([*had, *cameras]))
    kwargs.update(use_camera_obs=True, has_offscreen_renderer=True, camera_names=names,
                  camera_heights=size, camera_widths=size, camera_depths=False)
    return out


def _make_env_with(env_args: dict[str, Any], cameras: list[str], image_size: int, path: Path) -> Any:
    """The file's env with these camera observations; CameraError names a camera it lacks (robosuite
    says only "Current sensor for observable X_image is invalid")."""
    from guides_pl.envs.factory import make_env

    try:
        return make_env(env_args, camera=cameras, image_size=image_size)
    except Exception:
        with make_env(env_args, camera=[]) as plain:
            known = list(plain.env.sim.model.camera_names)
        unknown = [c for c in cameras if c not in known]
        if unknown:
            raise CameraError(f"{path}: {env_args['env_name']} has no camera {unknown}; it has {known}") from None
        raise


def render_file(path: str | Path, cameras: Sequence[str], image_size: int = 84, out: str | Path | None = None,
                force: bool = False, progress: bool = True) -> Path:
    """Write `obs/<camera>_image` and `next_obs/<camera>_image` (N, image_size, image_size, 3) uint8
    into every demo of the robomimic HDF5 `path`, rendered from its `states`; returns the output
    (`out`, or `path` itself, replaced through a temp file).

    Raises DatasetError when the file cannot be rendered (no `states`, no `env_args`, ...), before
    any env is built; CameraError for a camera the env does not have."""
    from guides_pl.progress import ProgressBar

    path = Path(path)
    target = Path(out) if out is not None else path
    cameras = list(dict.fromkeys(cameras))
    if not cameras or image_size < 1:
        raise ValueError(f"render needs at least one camera and image_size >= 1, got {cameras} / {image_size}")
    with open_readonly(path) as f:
        meta = read_file_meta(f, path)
        lengths = {d: _read_demo(f, path, d)[0].shape[0] for d in meta.demos}  # every demo checked first
        todo = [d for d in meta.demos if force or not all(
            _has_images(f[schema.DATA_GROUP][d], _image_key(c), lengths[d], image_size) for c in cameras)]
    if not todo and target == path:
        return target
    env = _make_env_with(meta.env_args, cameras, image_size, path)
    try:
        bar = ProgressBar(f"render {path.name}", len(todo), unit="demos", enabled=progress)
        with atomic_output(target, tag="render") as tmp:
            shutil.copy2(path, tmp)
            with h5py.File(tmp, "r+") as f:
                data = f[schema.DATA_GROUP]
                for i, demo in enumerate(todo):
                    states, actions, model = _read_demo(f, path, demo)
                    frames = render_demo(env, states, actions, model, cameras)
                    for c, imgs in frames.items():
                        for group, part in ((schema.KEY_OBS, imgs[:-1]), (schema.KEY_NEXT_OBS, imgs[1:])):
                            grp = data[demo].require_group(group)
                            if _image_key(c) in grp:
                                del grp[_image_key(c)]
                            grp.create_dataset(_image_key(c), data=part)
                    bar.update(i + 1)
                data.attrs[schema.ATTR_ENV_ARGS] = json.dumps(_with_cameras(meta.env_args, cameras, image_size),
                                                              indent=4)
                data.attrs[ATTR_RENDERED] = json.dumps({"cameras": cameras, "image_size": int(image_size)})
        bar.close()
    finally:
        env.close()
    return target


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="guides-pl render", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="robomimic HDF5 with per-demo `states` (e.g. a low-dim dataset)")
    p.add_argument("--out", default=None, help="output file (default: replace --data, through a temp file)")
    p.add_argument("--cameras", nargs="+", default=["agentview"], help="robosuite camera names")
    p.add_argument("--image-size", type=int, default=84, help="H = W of the images")
    p.add_argument("--force", action="store_true", help="render cameras the file already has at this size")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.image_size < 1:
        p.error(f"--image-size must be >= 1, got {args.image_size}")
    try:
        out = render_file(args.data, args.cameras, args.image_size, out=args.out, force=args.force,
                          progress=not args.quiet)
    except CameraError as err:
        print(f"guides-pl render: error: {err}", file=sys.stderr)
        return 2
    keys = ", ".join(_image_key(c) for c in args.cameras)
    print(f"{out}: obs/next_obs {keys} ({args.image_size}x{args.image_size})")
    return 0
