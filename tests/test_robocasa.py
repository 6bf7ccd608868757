"""RoboCasa (docs/lerobot.md): a kitchen env built through `make_env` from dataset-style env_args,
when robocasa and its kitchen assets are installed; skipped with the reason otherwise."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


def _robocasa_assets() -> Path | None:
    spec = importlib.util.find_spec("robocasa")
    if spec is None or spec.origin is None:
        return None
    assets = Path(spec.origin).parent / "models" / "assets"
    return assets if (assets / "textures").is_dir() or (assets / "objects").is_dir() else None


needs_robocasa = pytest.mark.skipif(
    importlib.util.find_spec("robocasa") is None or _robocasa_assets() is None,
    reason="robocasa is not installed here, or its kitchen assets are missing "
           "(pip install robocasa; python -m robocasa.scripts.download_kitchen_assets)",
)


@needs_robocasa
def test_robocasa_kitchen_env_builds_and_steps() -> None:
    import numpy as np
    import robocasa  # noqa: F401 - registers the kitchen environments with robosuite

    from guides_pl.envs.factory import make_env

    env_args = {"env_name": "PnPCounterToCab", "type": 1,
                "env_kwargs": {"robots": "PandaOmron", "controller_configs": None, "has_renderer": False,
                               "has_offscreen_renderer": False, "use_camera_obs": False, "control_freq": 20}}
    env = make_env(env_args, seed=0)
    try:
        obs = env.reset(seed=0)
        assert "robot0_eef_pos" in obs
        obs, *_ = env.step(np.zeros(env.action_dim))
        assert np.isfinite(obs["robot0_eef_pos"]).all()
    finally:
        env.close()
