"""The guided rollout path as one `GuidedRolloutPolicy.act`, loaded without Lightning, with the
Instructor's camera rendered lazily: same actions as the callback-based path (a golden file of the
shipped Lift policies), same pixels as eager rendering, and no `lightning` in a rollout process."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from golden_match import assert_matches_golden

ROOT = Path(__file__).resolve().parents[1]
FILES = ROOT / "model_zoo" / "files"
GOLDEN = ROOT / "tests" / "golden"


def _golden_module():
    spec = importlib.util.spec_from_file_location("make_guided_actions", GOLDEN / "make_guided_actions.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("case", ["instructor", "fixed", "control"])
def test_guided_rollouts_act_as_before(case: str) -> None:
    """Instructions and query counts of 12-step rollouts equal those the callback-based path
    (before `act`, eager Instructor camera) recorded in guided_actions.pt, and so do the actions,
    to float32 rounding (the file was written on another CPU: tests/golden_match.py)."""
    want = torch.load(GOLDEN / "guided_actions.pt", weights_only=True)[case]
    got = _golden_module().rollout(case)
    assert got["instructions"] == want["instructions"] and got["queries"] == want["queries"]
    assert_matches_golden(got["actions"], want["actions"])


def test_lazy_instructor_camera_gives_the_eager_pixels() -> None:
    """The Instructor's camera is off in the env (φ gate) and rendered on query steps only; its
    image equals the env's eager camera observation bitwise, and the rollout is the same."""
    from guides_pl.envs.factory import make_env
    from guides_pl.guidance.rollout_policy import from_spec

    mod = _golden_module()
    policy = from_spec(str(FILES / "lift-bct-guides.ckpt"), **mod.CASES["instructor"])
    assert policy.cameras == () and policy.lazy_cameras == ("agentview",)
    env = make_env(policy.model.metadata["env_args"], camera=["agentview"], image_size=policy.image_size)
    try:
        obs = env.reset(seed=1)
        rng = np.random.default_rng(0)
        for _ in range(3):
            obs, *_ = env.step(rng.uniform(-0.5, 0.5, env.action_dim))
        lazy = env.render("agentview", policy.image_size, policy.image_size)
        assert lazy.dtype == np.uint8 and lazy.shape == obs["agentview_image"].shape
        assert np.array_equal(lazy, obs["agentview_image"])
    finally:
        env.close()
    # rendering the Instructor's camera eagerly (in the env) or lazily gives the same rollout
    eager = mod.rollout("instructor", eager_cameras=True)
    lazy_run = mod.rollout("instructor")
    assert eager["instructions"] == lazy_run["instructions"] and torch.equal(eager["actions"], lazy_run["actions"])


def test_lazy_camera_without_an_env_is_a_clear_error() -> None:
    from guides_pl.guidance.rollout_policy import from_spec

    policy = from_spec(str(FILES / "lift-bct-guides.ckpt"), **_golden_module().CASES["instructor"])
    policy.reset()
    obs = {"robot0_eef_pos": np.zeros(3), "robot0_eef_quat": np.array([0, 0, 0, 1.0]),
           "robot0_gripper_qpos": np.zeros(2), "object": np.zeros(10)}
    obs = {k: obs.get(k, np.zeros(policy.obs_shapes[k])) for k in policy.obs_shapes}
    with pytest.raises(RuntimeError, match="bind_env"):
        policy(obs)


def test_lightning_free_loaders_give_the_lightning_modules_weights() -> None:
    from guides_pl.guidance.guided_model import load_guided_model
    from guides_pl.guidance.loading import load_guidance_module
    from guides_pl.policies.checkpoint import load_policy_module
    from guides_pl.policies.inference import load_inference_policy

    base = FILES / "lift-bct-base.ckpt"
    a, b = load_inference_policy(base).policy.state_dict(), load_policy_module(base).policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    for name in ("lift-bct-guides", "lift-bct-control"):
        model, module = load_guided_model(str(FILES / f"{name}.ckpt")), load_guidance_module(str(FILES / f"{name}.ckpt"))
        assert model.policy.inject_at == module.policy.inject_at
        ours = {**model.policy.state_dict(), **({} if model.aem is None else
                                                {f"aem.{k}": v for k, v in model.aem.state_dict().items()})}
        theirs = {k: v for k, v in module.state_dict().items() if not k.startswith("policy.")}
        theirs.update(module.policy.state_dict())
        assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
        g_model = model.guidance_for(["lift the cube"], ["Move the gripper down."])
        g_module = module.guidance_for(["lift the cube"], ["Move the gripper down."])
        assert (g_model is None and g_module is None) or torch.equal(g_model, g_module)


def test_rollout_policies_build_without_lightning() -> None:
    """In a fresh interpreter, building the base and the guided rollout policies from tiny
    checkpoints, and acting once, leaves `lightning` out of sys.modules."""
    code = f"""
import json, sys
import numpy as np
from guides_pl.evaluation.specs import PolicySpec, build_policy
base = build_policy(PolicySpec("checkpoint", {str(FILES / 'lift-bct-base.ckpt')!r}))
guided = build_policy(PolicySpec("guided", {str(FILES / 'lift-bct-guides.ckpt')!r},
                                 {{"source": "fixed", "instruction": "Move the gripper down."}}))
obs = {{k: np.zeros(v) for k, v in guided.obs_shapes.items()}}
base.reset(); guided.reset()
a, b = base(obs), guided(obs)
print(json.dumps({{"lightning": sorted(m for m in sys.modules if m.split(".")[0] == "lightning")[:3],
                  "shapes": [list(a.shape), list(b.shape)]}}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res == {"lightning": [], "shapes": [[7], [7]]}
