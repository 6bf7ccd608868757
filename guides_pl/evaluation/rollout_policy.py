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
  produce.

`GuidablePolicyRollout` adapts a `GuidablePolicy` to it: an observation history of `obs_horizon`
frames (padded by repeating the first frame, as the training windows are) and a queue of the
action chunk `act` returns, executed `n_action_steps` at a time. `DemoReplayPolicy` replays a
dataset's demos from their initial states: open-loop, it must succeed, which makes it the
end-to-end check of env rebuild, seeding and the runner.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from guides_pl.data import schema


@runtime_checkable
class RolloutPolicy(Protocol):
    def reset(self) -> None: ...

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...


def _image_size(shape: Sequence[int]) -> int:
    # (3, H, W) as batches carry them; accept (H, W, 3) too.
    return int(shape[1] if len(shape) == 3 and shape[0] in (1, 3) else shape[0])


class GuidablePolicyRollout:
    """A `GuidablePolicy` as a rollout policy (history + action chunks).

    Args:
        policy: the policy; `act({key: (1, T_o, *shape)}) -> (1, n_action_steps, A)` raw actions.
        obs_shapes: {key: shape} the policy reads (its `shape_meta["obs"]`); images (3, H, W).
        n_action_steps: how many actions of each chunk to execute before replanning (None: all).
        device: torch device for the policy.
    """

    def __init__(
        self,
        policy: Any,
        obs_shapes: dict[str, Sequence[int]],
        n_action_steps: int | None = None,
        device: str = "cpu",
    ) -> None:
        import torch

        if not obs_shapes:
            raise ValueError("GuidablePolicyRollout needs the policy's observation keys (shape_meta['obs'])")
        if n_action_steps is not None and n_action_steps < 1:
            raise ValueError(f"n_action_steps must be >= 1, got {n_action_steps}")
        self.device = torch.device("cuda" if device == "auto" and torch.cuda.is_available() else
                                   ("cpu" if device == "auto" else device))
        self.policy = policy.to(self.device).eval()
        self.obs_shapes = {k: tuple(int(d) for d in v) for k, v in obs_shapes.items()}
        self.obs_horizon = int(getattr(policy, "obs_horizon", 1))
        self.n_action_steps = n_action_steps
        image_keys = [k for k in self.obs_shapes if schema.is_image_key(k)]
        self.cameras: tuple[str, ...] = tuple(k[: -len(schema.IMAGE_SUFFIX)] for k in image_keys)
        sizes = {_image_size(self.obs_shapes[k]) for k in image_keys}
        if len(sizes) > 1:
            raise ValueError(f"cameras of different sizes are not supported: {sizes}")
        self.image_size: int = sizes.pop() if sizes else 84
        self._history: deque[dict[str, Any]] = deque(maxlen=self.obs_horizon)
        self._queue: deque[np.ndarray] = deque()

    def reset(self) -> None:
        self._history.clear()
        self._queue.clear()

    def _frame(self, obs: dict[str, np.ndarray]) -> dict[str, Any]:
        import torch

        frame = {}
        for key in self.obs_shapes:
            if key not in obs:
                raise KeyError(f"the policy reads observation {key!r}; the env gives {sorted(obs)}")
            value = torch.as_tensor(np.asarray(obs[key]))
            if schema.is_image_key(key):  # (H, W, 3) uint8 -> (3, H, W) float in [0, 1]
                value = value.permute(2, 0, 1).to(torch.float32) / 255.0
            else:
                value = value.to(torch.float32)
            frame[key] = value
        return frame

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        import torch

        frame = self._frame(obs)
        if not self._history:  # pad the first window by repeating the first frame
            self._history.extend([frame] * self.obs_horizon)
        else:
            self._history.append(frame)
        if not self._queue:
            batch = {k: torch.stack([f[k] for f in self._history])[None].to(self.device) for k in self.obs_shapes}
            with torch.no_grad():
                actions = self.policy.act(batch)
            if actions.dim() != 3 or actions.shape[0] != 1:
                raise ValueError(f"policy.act must return (1, n_action_steps, A), got {tuple(actions.shape)}")
            n = actions.shape[1] if self.n_action_steps is None else min(self.n_action_steps, actions.shape[1])
            self._queue.extend(actions[0, :n].detach().to("cpu", torch.float64).numpy())
        return self._queue.popleft()


def _obs_shapes_from(module: Any, checkpoint: str) -> dict[str, Sequence[int]]:
    shape_meta = getattr(module, "shape_meta", None)
    if not shape_meta:
        from guides_pl.evaluation.specs import read_checkpoint_metadata

        shape_meta = read_checkpoint_metadata(checkpoint).get("shape_meta") or {}
    return dict(shape_meta.get("obs", {}))


def from_checkpoint(
    checkpoint: str | None, n_action_steps: int | None = None, device: str = "cpu"
) -> GuidablePolicyRollout:
    """Builder for `PolicySpec(entry="checkpoint")`: a base-policy checkpoint (ours or robomimic's)."""
    if checkpoint is None:
        raise ValueError("PolicySpec(entry='checkpoint') needs a checkpoint path")
    from guides_pl.policies.checkpoint import load_policy_module

    module = load_policy_module(checkpoint)
    obs_shapes = _obs_shapes_from(module, checkpoint)
    if not obs_shapes:
        raise ValueError(f"{checkpoint}: no observation keys (field checkpoint['guides_pl']['shape_meta']['obs'])")
    return GuidablePolicyRollout(module.policy, obs_shapes, n_action_steps=n_action_steps, device=device)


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
