"""Build robosuite environments from robomimic `env_args` and give them robomimic's observation keys.

robomimic 0.3's `EnvRobosuite` imports `mujoco_py` and cannot be used with robosuite 1.5, so this
module re-implements the part of it we need on top of robosuite directly:

* `env_args` is robomimic's JSON dict `{"env_name", "type": 1, "env_kwargs": {...}}`; the
  kwargs go to `robosuite.make` unchanged, so a file written here can be replayed by robomimic
  and a robomimic file's `env_args` rebuilds its env here.
* Observations: every `robot0_*` key robosuite gives (except the concatenated proprio-state),
  `object` (= robosuite's `object-state`) and `<camera>_image` uint8 (H, W, 3), flipped right
  side up as robomimic does; besides, each object observable under robosuite's name
  (`cubeA_pos`, ...), the named parts of `object` (robomimic keeps only the whole).
* `get_state()` / `reset_to()` use the flattened MuJoCo state `[time, qpos, qvel]` that robomimic
  stores in `data/demo_i/states`.
"""

from __future__ import annotations

import copy
import logging
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from guides_pl.data.schema import IMAGE_SUFFIX, OBJECT
from guides_pl.envs.render_contexts import free_old_sims_on_hard_reset

ROBOSUITE_ENV_TYPE = 1  # robomimic's EnvType.ROBOSUITE_TYPE

# robosuite logs these at WARNING on every import / env construction; they are expected here
# (BASIC composite config carries parts a single Panda lacks, no private macros file).
_NOISE = (
    "private macro",
    "setup_macros.py",
    "robosuite_models",
    "mink-based whole-body IK",
    "but the robot does not have this component",
    "Loading controller configuration",
)


def _quiet_robosuite_logs() -> None:
    logger = logging.getLogger("robosuite_logs")
    if not any(getattr(f, "_guides_pl", False) for f in logger.filters):

        def _filter(record: logging.LogRecord) -> bool:
            msg = record.getMessage()
            return not any(n in msg for n in _NOISE)

        _filter._guides_pl = True  # type: ignore[attr-defined]
        logger.addFilter(_filter)


def _import_robosuite() -> Any:
    _quiet_robosuite_logs()
    import robosuite

    return robosuite


def default_env_kwargs(
    env_name: str, cameras: Sequence[str] = (), image_size: int = 84, robots: str = "Panda"
) -> dict[str, Any]:
    """robosuite kwargs as robomimic's datasets record them (OSC via the BASIC composite controller).

    `ignore_done=True`: the caller owns the horizon, as in robomimic (rollouts stop on success or
    after `horizon` steps)."""
    robosuite = _import_robosuite()
    cameras = list(cameras)
    return {
        "robots": [robots],
        "controller_configs": robosuite.load_composite_controller_config(controller="BASIC"),
        "has_renderer": False,
        "has_offscreen_renderer": bool(cameras),
        "ignore_done": True,
        "use_object_obs": True,
        "use_camera_obs": bool(cameras),
        "camera_names": cameras or ["agentview"],
        "camera_heights": int(image_size),
        "camera_widths": int(image_size),
        "camera_depths": False,
        "control_freq": 20,
        "reward_shaping": False,
    }


def default_env_args(env_name: str, cameras: Sequence[str] = (), image_size: int = 84) -> dict[str, Any]:
    """robomimic `env_args` for `env_name` with our default kwargs."""
    return {
        "env_name": env_name,
        "type": ROBOSUITE_ENV_TYPE,
        "env_kwargs": default_env_kwargs(env_name, cameras=cameras, image_size=image_size),
    }


def _as_camera_list(camera: str | Sequence[str] | None) -> list[str]:
    if camera is None:
        return []
    if isinstance(camera, str):
        return [c for c in camera.split(",") if c]
    return list(camera)


def _prepare_kwargs(env_args: dict[str, Any], cameras: list[str] | None, image_size: int) -> dict[str, Any]:
    if not isinstance(env_args, dict) or "env_name" not in env_args:
        raise ValueError(f"env_args must be robomimic's dict with 'env_name' and 'env_kwargs', got {env_args!r:.200}")
    env_type = env_args.get("type", ROBOSUITE_ENV_TYPE)
    if env_type != ROBOSUITE_ENV_TYPE:
        raise ValueError(f"env_args['type'] = {env_type!r}: only robosuite envs (type 1) are supported")
    kwargs = copy.deepcopy(env_args.get("env_kwargs", {}))
    if not kwargs:
        kwargs = default_env_kwargs(env_args["env_name"])
    kwargs.pop("env_name", None)
    kwargs.setdefault("robots", ["Panda"])
    if "controller_configs" not in kwargs:
        kwargs["controller_configs"] = _import_robosuite().load_composite_controller_config(controller="BASIC")
    kwargs["has_renderer"] = False  # headless; rendering goes through the offscreen context
    if cameras is not None and not cameras:
        # An explicit "no cameras" (e.g. a low-dim policy's rollouts of an image dataset's env):
        # no per-step rendering; the offscreen renderer stays for on-demand `render()` (videos).
        kwargs.update(use_camera_obs=False, has_offscreen_renderer=True)
    elif cameras:
        kwargs.update(
            use_camera_obs=True,
            has_offscreen_renderer=True,
            camera_names=cameras,
            camera_heights=int(image_size),
            camera_widths=int(image_size),
            camera_depths=False,
        )
    if kwargs.get("use_camera_obs"):
        kwargs["has_offscreen_renderer"] = True
    if kwargs.get("has_offscreen_renderer"):
        _preload_triton()  # any render context counts, also a freed one (low-dim env, then images)
    return kwargs


def _preload_triton() -> None:
    # Importing triton after a MuJoCo EGL context has existed segfaults (stack-facts.md). In a
    # process that already uses torch, load it now, before the first context exists.
    if "torch" in sys.modules and "triton" not in sys.modules:
        try:
            import triton  # noqa: F401
        except Exception:  # noqa: BLE001 - triton is optional (CPU-only torch builds)
            pass


def _register_extensions(robosuite: Any, env_name: str) -> None:
    """Envs of robosuite-based packages register on import (RoboCasa's kitchens); import the
    installed ones when `env_name` is not registered yet."""
    if env_name in robosuite.ALL_ENVIRONMENTS:
        return
    import importlib.util

    from guides_pl.data.tasks import VARIANT_PARENTS

    if env_name in VARIANT_PARENTS:
        importlib.import_module("guides_pl.envs.variants")  # registers the narrow variants
        return

    for package in ("robocasa", "mimicgen"):
        if importlib.util.find_spec(package) is not None:
            try:
                importlib.import_module(package)
            except Exception:  # noqa: BLE001 - a broken optional package must not hide the real error
                continue
        if env_name in robosuite.ALL_ENVIRONMENTS:
            return


class RobosuiteEnv:
    """A robosuite env speaking robomimic's observation / state conventions.

    Attributes:
        env: the wrapped `robosuite` environment.
        env_args: robomimic's `env_args` that rebuild this env (JSON-serializable).
        env_name: robosuite's registered name.
        action_dim: A (7 for a single arm under OSC + gripper).
        camera_names: cameras whose `<camera>_image` appears in observations.
    """

    def __init__(self, env_args: dict[str, Any], camera: str | Sequence[str] | None = None, image_size: int = 84,
                 seed: int | None = None) -> None:
        robosuite = _import_robosuite()
        cameras = None if camera is None else _as_camera_list(camera)
        kwargs = _prepare_kwargs(env_args, cameras, image_size)
        self.env_name: str = env_args["env_name"]
        _register_extensions(robosuite, self.env_name)
        self.env_args: dict[str, Any] = {"env_name": self.env_name, "type": ROBOSUITE_ENV_TYPE, "env_kwargs": kwargs}
        try:
            self.env = robosuite.make(self.env_name, seed=seed, **kwargs)
        except Exception as err:  # robosuite raises bare Exceptions for unknown names
            if self.env_name not in robosuite.ALL_ENVIRONMENTS:
                raise ValueError(
                    f"unknown robosuite environment {self.env_name!r}; registered: {sorted(robosuite.ALL_ENVIRONMENTS)}"
                ) from err
            raise
        free_old_sims_on_hard_reset(self.env)
        from robosuite import macros

        self._flip = macros.IMAGE_CONVENTION == "opengl"
        self.camera_names: list[str] = list(kwargs.get("camera_names", [])) if kwargs.get("use_camera_obs") else []
        if isinstance(kwargs.get("camera_names"), str) and kwargs.get("use_camera_obs"):
            self.camera_names = [kwargs["camera_names"]]
        low, _ = self.env.action_spec
        self.action_dim: int = int(low.shape[0])
        self._last_obs: dict[str, np.ndarray] | None = None

    # -- observations ---------------------------------------------------------------------------
    def _convert(self, raw: dict[str, Any]) -> dict[str, np.ndarray]:
        obs: dict[str, np.ndarray] = {}
        for key, value in raw.items():
            if key.endswith(IMAGE_SUFFIX):
                img = np.asarray(value)
                obs[key] = np.ascontiguousarray(img[::-1] if self._flip else img)
            elif key.startswith("robot0_") and not key.endswith("proprio-state"):
                obs[key] = np.array(value, dtype=np.float64)
            elif not key.endswith("-state") and not key.startswith("robot"):
                # the object observables under robosuite's names (cubeA_pos, ...): the parts of
                # `object` a partly blind policy may be given (see envs/object_keys.py)
                obs[key] = np.array(value, dtype=np.float64)
        if "object-state" in raw:
            obs[OBJECT] = np.array(raw["object-state"], dtype=np.float64)
        return obs

    def get_observation(self) -> dict[str, np.ndarray]:
        """Current observation (forces robosuite to refresh its sensors)."""
        return self._convert(self.env._get_observations(force_update=True))

    # -- episode control ------------------------------------------------------------------------
    def reseed(self, seed: int) -> None:
        """Reset robosuite's RNG in place: the placement samplers and the robot's init-noise share
        this one Generator object, so every source of reset randomness follows `seed`."""
        fresh = np.random.default_rng(seed)
        rng = getattr(self.env, "rng", None)
        if isinstance(rng, np.random.Generator) and type(rng.bit_generator) is type(fresh.bit_generator):
            rng.bit_generator.state = fresh.bit_generator.state
        else:
            self.env.rng = fresh
        np.random.seed(seed % 2**32)  # envs outside robosuite core (e.g. RoboCasa) may use the global RNG

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start an episode; with `seed`, its initial state is a function of `seed` alone.

        Returns the observation dict {key: (D,) float64 | (H, W, 3) uint8}."""
        if seed is not None:
            self.reseed(seed)
        self._last_obs = self._convert(self.env.reset())
        return self._last_obs

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]:
        """Apply `action` (A,) in [-1, 1]; returns (obs, reward, done, info).

        `done` is robosuite's (always False under `ignore_done=True`): as in robomimic, callers stop
        on `is_success()` or their horizon. `info["success"]` is `is_success()` after the step."""
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape[0] != self.action_dim:
            raise ValueError(f"{self.env_name}: action has {action.shape[0]} dims, the env takes {self.action_dim}")
        raw, reward, done, info = self.env.step(np.clip(action, -1.0, 1.0))
        self._last_obs = self._convert(raw)
        info = dict(info)
        info["success"] = self.is_success()
        return self._last_obs, float(reward), bool(done), info

    def is_success(self) -> bool:
        return bool(self.env._check_success())

    def get_state(self) -> np.ndarray:
        """Flattened MuJoCo state `[time, qpos, qvel]` (S,), robomimic's `states` row."""
        return np.array(self.env.sim.get_state().flatten())

    def get_model_xml(self) -> str:
        """The MJCF of the current episode (robomimic's per-demo `model_file` attribute)."""
        return self.env.sim.model.get_xml()

    def reset_to(self, state: np.ndarray | dict[str, Any]) -> dict[str, np.ndarray]:
        """Set the simulator to a stored state and return its observation.

        `state` is a flattened state (S,) or robomimic's dict {"model": xml, "states": (S,)};
        with "model", the scene is rebuilt from the xml first (restores object meshes/poses)."""
        if isinstance(state, dict):
            if "model" in state:
                self.env.reset()
                self.env.reset_from_xml_string(self.env.edit_model_xml(state["model"]))
                self.env.sim.reset()
            if "states" not in state:
                return self.get_observation()
            state = state["states"]
        flat = np.asarray(state, dtype=np.float64).reshape(-1)
        expected = self.get_state().shape[0]
        if flat.shape[0] != expected:
            raise ValueError(f"{self.env_name}: state has {flat.shape[0]} entries, this env's state has {expected}")
        self.env.sim.set_state_from_flattened(flat)
        self.env.sim.forward()
        self._last_obs = self.get_observation()
        return self._last_obs

    # -- rendering ------------------------------------------------------------------------------
    def render(self, camera: str = "agentview", height: int = 84, width: int = 84) -> np.ndarray:
        """RGB image (height, width, 3) uint8 from `camera`, right side up."""
        sim = self.env.sim
        if sim._render_context_offscreen is None:
            _preload_triton()
            from robosuite.utils.binding_utils import MjRenderContextOffscreen

            ctx = MjRenderContextOffscreen(sim, device_id=getattr(self.env, "render_gpu_device_id", -1))
            ctx.vopt.geomgroup[0] = 0  # collision meshes off, visual meshes on (robosuite's default)
            ctx.vopt.geomgroup[1] = 1
        img = sim.render(camera_name=camera, height=int(height), width=int(width))
        return np.ascontiguousarray(img[::-1] if self._flip else img)

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> RobosuiteEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RobosuiteEnv({self.env_name!r}, cameras={self.camera_names}, action_dim={self.action_dim})"


def make_env(env_args: dict[str, Any], camera: str | Sequence[str] | None = None, image_size: int = 84,
             seed: int | None = None) -> RobosuiteEnv:
    """Build the env that `env_args` (robomimic's dict, e.g. a dataset's `data.attrs["env_args"]`)
    describes.

    Args:
        env_args: {"env_name": str, "type": 1, "env_kwargs": {...}}; empty `env_kwargs` get our
            defaults (Panda, OSC via the BASIC composite controller, 20 Hz).
        camera: None keeps the cameras `env_kwargs` asks for (none for low-dim files); a name
            (or names, list or comma-separated) gives exactly those `<camera>_image`
            (image_size, image_size, 3) uint8 observations; an empty list or "" gives none (no
            per-step rendering; `render()` still works).
        image_size: H = W of camera observations when `camera` is given.
        seed: seeds robosuite's RNG (object placement, initial joint noise).
    """
    return RobosuiteEnv(env_args, camera=camera, image_size=image_size, seed=seed)
