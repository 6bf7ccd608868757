"""Writes tests/golden/guided_actions.pt: the actions, instructions and query steps of short
guided rollouts of the shipped Lift GUIDES policy in a real Lift env, computed by the code before
the guided rollout path was rewritten as one `GuidedRolloutPolicy.act` with lazy Instructor-camera
rendering (commit after 'policies: the Lightning modules ... move'). The test
`test_guided_act.py::test_guided_rollouts_act_as_before` checks the current code gives the same
actions bit for bit. Run from the repo root: `python3 tests/golden/make_guided_actions.py`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
FILES = ROOT / "model_zoo" / "files"
STEPS, SEED = 12, 3
# (name, from_spec options): the Instructor (image, φ gate), the control arm, a fixed instruction.
CASES: dict[str, dict[str, Any]] = {
    "instructor": {"source": "instructor", "instructor": {"checkpoint": str(FILES / "lift-instructor-tiny.tar.gz"),
                                                         "camera": "agentview"},
                   "gate": "phi", "tau_sim": 0.999, "image_size": 32},
    "fixed": {"source": "fixed", "instruction": "Move the gripper down.", "gate": "phi", "tau_sim": 0.95},
}
CKPT = {"instructor": "lift-bct-guides", "fixed": "lift-bct-guides", "control": "lift-bct-control"}


def rollout(name: str, eager_cameras: bool = False) -> dict[str, Any]:
    """One episode of `STEPS` steps; returns actions (STEPS, 7) float64, instructions, queries."""
    from guides_pl.envs.factory import make_env
    from guides_pl.guidance.rollout_policy import from_spec

    torch.set_num_threads(1)
    policy = from_spec(str(FILES / f"{CKPT[name]}.ckpt"), **CASES.get(name, {"source": "none"}))
    cams = [*policy.cameras, *getattr(policy, "lazy_cameras", ())] if eager_cameras else list(policy.cameras)
    env = make_env(policy.model.metadata["env_args"] if hasattr(policy, "model") else
                   policy.module.base.metadata["env_args"], camera=cams, image_size=policy.image_size)
    try:
        bind = getattr(policy, "bind_env", None)
        if bind is not None:
            bind(env)
        torch.manual_seed(SEED)
        obs = env.reset(seed=SEED)
        policy.reset()
        actions, instructions = [], []
        for _ in range(STEPS):
            a = np.asarray(policy(obs), dtype=np.float64)
            actions.append(a)
            instructions.append(policy.instruction)
            obs, *_ = env.step(a)
        stats = policy.episode_stats()
    finally:
        env.close()
    return {"actions": torch.as_tensor(np.stack(actions)), "instructions": instructions,
            "queries": int(stats.get("instructor_queries", 0))}


if __name__ == "__main__":
    out = {n: rollout(n) for n in ("instructor", "fixed", "control")}
    torch.save(out, Path(__file__).with_name("guided_actions.pt"))
    print({n: (v["queries"], v["instructions"][:3], v["actions"][0].tolist()) for n, v in out.items()})
