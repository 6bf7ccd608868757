"""Shared fixtures: small real data collected in robosuite once per test session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    # 2-core machines: intra-op threads fight the test runner and each other.
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def lift_hdf5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four successful Lift demos from the scripted expert, low-dim obs, with labels absent."""
    from guides_pl.envs.collect import collect

    out = tmp_path_factory.mktemp("data") / "lift.hdf5"
    return collect(task="Lift", n_episodes=4, out_path=out, seed=0, workers=1)


@pytest.fixture(scope="session")
def lift_hdf5_images(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two Lift demos with a 32x32 `agentview` camera."""
    from guides_pl.envs.collect import collect

    out = tmp_path_factory.mktemp("data_img") / "lift_img.hdf5"
    return collect(task="Lift", n_episodes=2, out_path=out, seed=0, workers=1, cameras=("agentview",), image_size=32)
