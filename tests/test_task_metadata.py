"""Task-specific numbers come from the task's metadata (`instructor.labelers.OBJECT_SPECS`), not
special cases in the rollout core: the nearest-neighbour oracle read the can's position from
`object[0:3]` (its object-to-gripper vector) because only Door had a case of its own."""

from __future__ import annotations

from pathlib import Path

import pytest

from guides_pl.instructor.labelers import object_spec


@pytest.mark.parametrize(("env", "pos"), [("Lift", (0, 3)), ("StackNarrow", (0, 3)), ("Door", (3, 6)),
                                          ("PickPlaceCan", (7, 10)), ("PickPlaceCanNarrow", (7, 10))])
def test_object_position_slices_come_from_the_task(env: str, pos: tuple[int, int]) -> None:
    assert object_spec(env).pos_slice == pos


def test_the_demo_oracle_reads_the_object_where_the_task_puts_it(tiny_guides_ckpt: tuple[Path, Path]) -> None:
    from guides_pl.guidance.guided_model import load_guided_model
    from guides_pl.guidance.rollout_policy import build_source

    ckpt, labeled = tiny_guides_ckpt
    model = load_guided_model(str(ckpt))
    for env, want in (("Lift", slice(0, 3)), ("PickPlaceCanNarrow", slice(7, 10)), ("Door", slice(3, 6))):
        model.metadata.setdefault("env_args", {})["env_name"] = env
        src, _ = build_source("oracle", model, "next_action", None, str(labeled), None, 0, "cpu")
        assert src.object_slice == want, env
