"""Run one scripted-expert episode and record it the way robomimic stores a demo.

Step t records the observation and flattened MuJoCo state *before* action t, the action, the
reward after it, `next_obs` (the observation after it) and `done` (1 on success or at the last
step, robomimic's `done_mode=2`). An episode succeeds when the expert has finished its script and
the task check holds at that moment; an episode that reaches its horizon first fails.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from guides_pl.envs.experts import ScriptedExpert
from guides_pl.envs.factory import RobosuiteEnv


@dataclass
class Episode:
    """One recorded episode of N steps (arrays are (N, ...))."""

    seed: int
    success: bool
    actions: np.ndarray
    states: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    obs: dict[str, np.ndarray]
    next_obs: dict[str, np.ndarray]
    phases: list[str]
    model_file: str

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def _stack(frames: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.stack([f[k] for f in frames]) for k in frames[0]}


def run_episode(env: RobosuiteEnv, expert: ScriptedExpert, seed: int, horizon: int,
                record: bool = True) -> Episode:
    """Reset `env` and `expert` with `seed` and roll the expert out for at most `horizon` steps.

    With `record=False` only `seed`, `success` and the length are meaningful (for benchmarks)."""
    obs = env.reset(seed=seed)
    model_file = env.get_model_xml() if record else ""
    expert.reset(env, seed)
    obs_l: list[dict[str, np.ndarray]] = []
    next_l: list[dict[str, np.ndarray]] = []
    states, actions, rewards, successes, phases = [], [], [], [], []
    success = False
    for _ in range(horizon):
        if record:
            states.append(env.get_state())
            obs_l.append(obs)
        action = expert.act()
        obs, reward, _, info = env.step(action)
        actions.append(action)
        rewards.append(reward)
        successes.append(info["success"])
        phases.append(expert.phase)
        if record:
            next_l.append(obs)
        if expert.finished:
            success = bool(info["success"])
            break
    n = len(actions)
    dones = np.array(successes, dtype=np.int64)
    dones[-1] = 1
    if not record:
        return Episode(seed, success, np.zeros((n, 0)), np.zeros((n, 0)), np.zeros(n), dones, {}, {}, phases, "")
    return Episode(
        seed=seed,
        success=success,
        actions=np.asarray(actions, dtype=np.float64),
        states=np.asarray(states, dtype=np.float64),
        rewards=np.asarray(rewards, dtype=np.float64),
        dones=dones,
        obs=_stack(obs_l),
        next_obs=_stack(next_l),
        phases=phases,
        model_file=model_file,
    )
