"""Narrow-placement variants (guides_pl.envs.variants): objects start where the docstring says,
and everything keyed by task name (expert, task text, labels) is the parent task's."""

from __future__ import annotations

import numpy as np
import pytest

from guides_pl.envs.experts import get_expert
from guides_pl.envs.factory import RobosuiteEnv, default_env_args
from guides_pl.envs.tasks import VARIANT_PARENTS, parent_task, task_description
from guides_pl.instructor.labelers import OBJECT_SPECS


@pytest.mark.parametrize("variant", sorted(VARIANT_PARENTS))
def test_variant_keys_resolve_to_the_parent(variant: str) -> None:
    parent = VARIANT_PARENTS[variant]
    assert parent_task(variant) == parent and parent_task(parent) == parent
    assert task_description(variant) == task_description(parent)
    assert type(get_expert(variant)) is type(get_expert(parent))
    assert parent in OBJECT_SPECS


def _positions(env_name: str, seeds: range) -> np.ndarray:
    env = RobosuiteEnv(default_env_args(env_name))
    raw = env.env
    out = []
    for s in seeds:
        env.reset(seed=s)
        if env_name == "StackNarrow":
            out.append([raw.sim.data.body_xpos[raw.cubeA_body_id][:2], raw.sim.data.body_xpos[raw.cubeB_body_id][:2]])
        else:
            out.append([raw.sim.data.body_xpos[raw.obj_body_id["Can"]][:2] - raw.bin1_pos[:2]])
    env.close()
    return np.asarray(out)


def test_stack_narrow_cubes_start_in_their_squares() -> None:
    pos = _positions("StackNarrow", range(6))
    a, b = pos[:, 0], pos[:, 1]
    assert np.abs(a[:, 0]).max() <= 0.03 + 1e-6 and np.abs(a[:, 1] + 0.10).max() <= 0.03 + 1e-6
    assert np.abs(b[:, 0]).max() <= 0.02 + 1e-6 and np.abs(b[:, 1] - 0.10).max() <= 0.02 + 1e-6
    assert len({tuple(np.round(p, 4)) for p in a}) == 6  # still random within the square


def test_can_narrow_starts_near_the_bin_centre() -> None:
    rel = _positions("PickPlaceCanNarrow", range(6))[:, 0]
    assert np.abs(rel).max() <= 0.03 + 1e-6
    assert len({tuple(np.round(p, 4)) for p in rel}) == 6
