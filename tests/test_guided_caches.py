"""The guided rollout's caches: the window cache's pinned parameter versions (one walk per
planning step, re-read after the block), g per (task, instruction) dropped when ψ_η changes, and
the task description embedded when the policy is built. On the shipped Lift GUIDES checkpoint and
a real Lift env."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import torch
from torch import nn

from guides_pl.policies.frame_cache import WindowCache

ROOT = Path(__file__).resolve().parents[1]
GUIDES = ROOT / "model_zoo" / "files" / "lift-bct-guides.ckpt"
INSTRUCTION = "Move the gripper down."


def _fixed_policy(task: str | None = None):
    from guides_pl.guidance.rollout_policy import from_spec

    return from_spec(str(GUIDES), source="fixed", instruction=INSTRUCTION, gate="phi", task=task)


def test_pinned_versions_are_read_once_and_afresh_after_the_block() -> None:
    torch.manual_seed(0)
    lin = nn.Linear(3, 4).eval()
    cache = WindowCache()
    x = {"a": torch.randn(1, 5, 3)}
    compute = lambda inp: lin(inp["a"])  # noqa: E731 - per frame: (1, T, 3) -> (1, T, 4)
    with torch.no_grad():
        with cache.pinned():
            first, same0 = cache.frames(x, lin.parameters(), compute)
            again, same1 = cache.frames(x, lin.parameters(), compute)
        assert (same0, same1) == (False, True) and again is first
        assert cache.version_walks == 1  # the second call never walked the parameters
        lin.weight.add_(1.0)  # an in-place update after the block: seen at the next call
        fresh, same2 = cache.frames(x, lin.parameters(), compute)
        assert not same2 and cache.version_walks == 2 and cache.hits["miss"] == 2
        assert torch.equal(fresh, lin(x["a"])) and not torch.equal(fresh, first)
        cache.frames(x, lin.parameters(), compute)  # unpinned: every call walks
        assert cache.version_walks == 3


def test_gate_and_act_walk_the_parameters_once_per_planning_step() -> None:
    from guides_pl.envs.factory import make_env

    policy = _fixed_policy()
    env = make_env(policy.model.metadata["env_args"], camera=list(policy.cameras), image_size=policy.image_size)
    try:
        obs = env.reset(seed=0)
        policy.reset()
        cache = policy.policy.window_cache
        walks0, same0 = cache.version_walks, cache.hits["same"]
        for _ in range(5):
            obs, *_ = env.step(policy(obs))
    finally:
        env.close()
    assert policy.stepper.n_plans == 5
    assert cache.version_walks - walks0 == 5  # gate's φ + act's φ: one walk per plan
    assert cache.hits["same"] - same0 == 5  # act read the gate's φ pass of the same window


def test_g_cache_serves_repeats_and_drops_g_when_psi_changes() -> None:
    policy = _fixed_policy()
    aem, enc = policy.model.aem, policy.model.text_encoder
    with torch.no_grad():
        g = policy._guidance(INSTRUCTION)
        assert policy._guidance(INSTRUCTION) is g  # served from the cache
        assert torch.equal(g, aem.embed_texts(enc, [policy.task], [INSTRUCTION]))
        aem.ffn[-1].bias.add_(0.5)  # an in-place update of ψ (an optimizer step, load_state_dict)
        g_new = policy._guidance(INSTRUCTION)
        want = aem.embed_texts(enc, [policy.task], [INSTRUCTION])
    assert torch.equal(g_new, want) and not torch.equal(g_new, g)  # a stale g would fail here
    other_task = policy.task + " Then hold it."
    policy.task = other_task
    with torch.no_grad():
        g_task = policy._guidance(INSTRUCTION)
        assert torch.equal(g_task, aem.embed_texts(enc, [other_task], [INSTRUCTION]))
    assert not torch.equal(g_task, g_new)


def test_task_embedded_at_build_gives_the_bits_of_a_fresh_encoder() -> None:
    from guides_pl.guidance.text_encoder import TextEncoder

    task = f"Lift the cube ({uuid.uuid4().hex[:8]})."  # never embedded before in this process
    policy = _fixed_policy(task)
    assert policy.model.text_encoder.cached_tokens(task)
    with torch.no_grad():
        g = policy._guidance(INSTRUCTION)
        fresh = policy.model.aem.embed_texts(TextEncoder(policy.model.text_encoder_name), [task], [INSTRUCTION])
    assert torch.equal(g, fresh)
    assert np.isfinite(g.numpy()).all()
