"""Rollout policies: what a worker calls once per env step.

The protocol (docs/architecture.md, "Rollout policies"):

* `reset()` before every episode;
* `__call__(obs) -> action (A,)` with `obs` the env's dict {key: (D,) | (H, W, 3) uint8};
* optional `start_episode(index, seed) -> state | None`: a state for `RobosuiteEnv.reset_to`
  (robomimic's {"model": xml, "states": (S,)}), to start from a stored initial state;
* optional `episode_stats() -> dict[str, float]`, read after the episode: guided policies report
  `instructor_time_s` (seconds spent in the Instructor; the runner books it separately from the
  policy's time), `instructor_queries`, `query_rate`;
* optional `end_episode(success: bool)`, called after the episode (a Reflector stores the
  (condition, action) pairs of successful episodes in its execution log);
* optional `cameras: tuple[str, ...]` and `image_size: int`: camera observations the env must
  produce at every step;
* optional `lazy_cameras: tuple[str, ...]`: cameras the policy renders itself, on the steps it
  needs them, through the env it gets from `bind_env(env)` (a guided policy's Instructor camera).

`GuidablePolicyRollout` adapts a `GuidablePolicy` to it: an observation history of `obs_horizon`
frames (padded by repeating the first frame, as the training windows are) and a queue of the
action chunk `act` returns, executed `n_action_steps` at a time. `DemoReplayPolicy` replays a
dataset's demos from their initial states: open-loop, it must succeed, which makes it the
end-to-end check of env rebuild, seeding and the runner.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from guides_pl.data import schema
from guides_pl.policies.rollout import GuidablePolicyRollout


@runtime_checkable
class RolloutPolicy(Protocol):
    def reset(self) -> None: ...

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...


def from_checkpoint(
    checkpoint: str | None, n_action_steps: int | None = None, device: str = "cpu"
) -> GuidablePolicyRollout:
    """Builder for `PolicySpec(entry="checkpoint")`: a base-policy checkpoint (ours or robomimic's),
    loaded without Lightning (`guides_pl.policies.checkpoint.load_policy`)."""
    if checkpoint is None:
        raise ValueError("PolicySpec(entry='checkpoint') needs a checkpoint path")
    from guides_pl.policies.checkpoint import load_policy

    loaded = load_policy(checkpoint)
    obs_shapes = dict(loaded.shape_meta.get("obs") or {})
    if not obs_shapes:
        raise ValueError(f"{checkpoint}: no observation keys (field checkpoint['guides_pl']['shape_meta']['obs'])")
    return GuidablePolicyRollout(loaded.policy, obs_shapes, n_action_steps=n_action_steps, device=device)


class DemoReplayPolicy:
    """Replays a dataset's demos open-loop, each from its own initial state.

    Episode i replays demo `demos[i % len(demos)]`: `start_episode` returns that demo's stored
    initial state (and MJCF), `__call__` its recorded actions in order, then holds the last one.

    Args:
        dataset: robomimic HDF5 path.
        demos: demo names (default: all, in index order).
    """

    def __init__(self, dataset: str | Path, demos: Sequence[str] | None = None) -> None:
        import h5py

        self.dataset = str(dataset)
        with h5py.File(self.dataset, "r") as f:
            data = f[schema.DATA_GROUP]
            names = list(demos) if demos else sorted(data, key=lambda n: int(n[len(schema.DEMO_PREFIX):]))
            if not names:
                raise ValueError(f"{self.dataset}: no demos under '{schema.DATA_GROUP}'")
            self._demos = []
            for name in names:
                if name not in data:
                    raise KeyError(f"{self.dataset}: no demo '{schema.DATA_GROUP}/{name}'")
                g = data[name]
                model = g.attrs.get(schema.ATTR_MODEL_FILE)
                self._demos.append({
                    "name": name,
                    "actions": np.asarray(g[schema.KEY_ACTIONS], dtype=np.float64),
                    "state": np.asarray(g[schema.KEY_STATES][0], dtype=np.float64),
                    "model": model.decode() if isinstance(model, bytes) else model,
                })
        self._actions: np.ndarray = self._demos[0]["actions"]
        self._t = 0

    def start_episode(self, index: int, seed: int) -> dict[str, Any]:
        demo = self._demos[index % len(self._demos)]
        self._actions = demo["actions"]
        state: dict[str, Any] = {"states": demo["state"]}
        if demo["model"]:
            state["model"] = demo["model"]
        return state

    def reset(self) -> None:
        self._t = 0

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        action = self._actions[min(self._t, len(self._actions) - 1)]
        self._t += 1
        return action


def from_demos(checkpoint: str | None = None, dataset: str | None = None,
               demos: Sequence[str] | None = None) -> DemoReplayPolicy:
    """Builder for `PolicySpec(entry="replay", options={"dataset": path})`."""
    path = dataset or checkpoint
    if path is None:
        raise ValueError("PolicySpec(entry='replay') needs options={'dataset': <hdf5 path>}")
    return DemoReplayPolicy(path, demos=demos)
