"""Writes tests/golden/zoo_actions.pt: the actions the shipped Lift zoo policies take on fixed
inputs, computed by the code before `inject_at` existed (commit 1d26a7c). The test
`test_policy_inject_at.py::test_zoo_files_act_as_before` checks the current code gives the same
tensors bit for bit. Run from the repo root: `python3 tests/golden/make_zoo_actions.py`."""

from __future__ import annotations

from pathlib import Path

import torch

from guides_pl.guidance.loading import load_guidance_module
from guides_pl.policies.checkpoint import load_policy_module

ROOT = Path(__file__).resolve().parents[2]
FILES = ROOT / "model_zoo" / "files"
TASK, INSTRUCTION = "lift the cube", "Move the gripper down."


def fixed_obs(shape_meta: dict, batch: int = 3, frames: int = 10) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(1234)
    return {k: torch.randn(batch, frames, *v, generator=gen) for k, v in sorted(shape_meta["obs"].items())}


def actions(name: str) -> dict[str, torch.Tensor]:
    torch.set_num_threads(1)  # as tests/conftest.py: the text encoder's sums depend on the split
    path = FILES / f"{name}.ckpt"
    if name.endswith("base"):
        module = load_policy_module(str(path)).eval()
        g = None
        shape_meta = module.shape_meta
    else:
        module = load_guidance_module(str(path)).eval()
        g = module.guidance_for([TASK] * 3, [INSTRUCTION] * 3)
        shape_meta = module.base.metadata["shape_meta"]
    obs = fixed_obs(shape_meta)
    torch.manual_seed(0)
    a = module.policy.act(obs, guidance=g)
    with torch.no_grad():
        loss = module.policy.compute_loss({"obs": obs, "actions": a.expand(-1, 10, -1).clone()}, guidance=g)["loss"]
    return {"obs": obs, "actions": a, "loss": loss}


if __name__ == "__main__":
    out = {n: actions(n) for n in ("lift-bct-base", "lift-bct-control", "lift-bct-guides")}
    torch.save(out, Path(__file__).with_name("zoo_actions.pt"))
    print({n: v["actions"][0, 0].tolist() for n, v in out.items()})
