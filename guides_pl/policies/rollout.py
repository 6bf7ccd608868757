"""A `GuidablePolicy` stepped one control step at a time: observation history + action chunks.

Shared by every rollout policy (plain base policies in `guides_pl.evaluation`, guided ones in
`guides_pl.guidance`): the history of `obs_horizon` frames is padded at an episode's start by
repeating the first frame (as robomimic's frame stacking does), and a chunk of `n_action_steps`
actions is executed before the policy plans again. A base rollout calls it (`rollout(obs)`); a
guided one (`guides_pl.guidance.rollout_policy.GuidedRolloutPolicy.act`) takes the three steps
itself: `observe(obs)` gives the window when a plan is due, it computes g, then
`plan(window, guidance=g)` runs `policy.act(window, guidance=g)` (the seam
`decode(encode(obs) + g)`) and `next_action()` pops the queue.

Two rollout-only speed-ups, taken when the policy offers them (the BC-Transformer does): its
`window_cache` is switched on (per-frame encoder outputs of the previous window are reused, only
the new frame is encoded; `guides_pl.policies.frame_cache`), and `act(..., last_only=True)`
computes the current frame's output only. Both give the same actions up to float rounding
(tests/test_policy_rollout_cache.py).
"""

from __future__ import annotations

import inspect
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from guides_pl.data import schema
from guides_pl.policies.frame_cache import WindowCache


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
        fast: take the policy's rollout speed-ups when it has them (see the module docstring);
            False calls `policy.act(batch, guidance=g)` on the full window, nothing reused.
    """

    def __init__(
        self,
        policy: Any,
        obs_shapes: dict[str, Sequence[int]],
        n_action_steps: int | None = None,
        device: str = "cpu",
        fast: bool = True,
    ) -> None:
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
        if fast and hasattr(policy, "window_cache") and policy.window_cache is None:
            policy.window_cache = WindowCache()
        takes_last_only = "last_only" in inspect.signature(policy.act).parameters
        self._act_kwargs = {"last_only": True} if fast and takes_last_only else {}
        self.n_plans = 0  # planning steps since reset
        self._history: deque[dict[str, Any]] = deque(maxlen=self.obs_horizon)
        self._queue: deque[np.ndarray] = deque()

    def reset(self) -> None:
        self._history.clear()
        self._queue.clear()
        self.n_plans = 0
        if getattr(self.policy, "window_cache", None) is not None:
            self.policy.window_cache.clear()

    def _frame(self, obs: Mapping[str, np.ndarray]) -> dict[str, Any]:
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

    def observe(self, obs: Mapping[str, np.ndarray]) -> dict[str, Tensor] | None:
        """Add `obs` to the history; the window {key: (1, T_o, *shape)} on `device` when a plan is
        due (the action queue is empty), else None."""
        frame = self._frame(obs)
        if not self._history:  # pad the first window by repeating the first frame
            self._history.extend([frame] * self.obs_horizon)
        else:
            self._history.append(frame)
        if self._queue:
            return None
        return {k: torch.stack([f[k] for f in self._history])[None].to(self.device) for k in self.obs_shapes}

    def plan(self, window: dict[str, Tensor], guidance: Tensor | None = None) -> None:
        """Queue the next action chunk: `policy.act(window, guidance=g)`, g None, (1, D) or (1, T_o, D)."""
        with torch.no_grad():
            actions = self.policy.act(window, guidance=guidance, **self._act_kwargs)
        if actions.dim() != 3 or actions.shape[0] != 1:
            raise ValueError(f"policy.act must return (1, n_action_steps, A), got {tuple(actions.shape)}")
        n = actions.shape[1] if self.n_action_steps is None else min(self.n_action_steps, actions.shape[1])
        self._queue.extend(actions[0, :n].detach().to("cpu", torch.float64).numpy())
        self.n_plans += 1

    def next_action(self) -> np.ndarray:
        """The next queued action (A,) float64."""
        return self._queue.popleft()

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """One control step of a base rollout (no guidance): the action (A,) to execute."""
        window = self.observe(obs)
        if window is not None:
            self.plan(window)
        return self.next_action()
