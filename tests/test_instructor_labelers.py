"""Kinematic labeler and `guides-pl label`: phases from motion, atomic writes, bad input."""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

import h5py
import numpy as np
import pytest

from guides_pl.data import schema
from guides_pl.instructor.demo_io import iter_demos, read_labels
from guides_pl.instructor.label_cli import main as label_main
from guides_pl.instructor.labelers import KinematicLabeler, action_verb, kinematic_labeler_from_name


def _scripted_lift(n_approach: int = 20, n_descend: int = 15, n_grasp: int = 8, n_lift: int = 20):
    """A hand-written Lift trajectory: approach above the cube, descend, close, lift."""
    cube = np.array([0.0, 0.0, 0.82])
    pos, width, obj = [], [], []

    def add(p: np.ndarray, w: float, o: np.ndarray) -> None:
        pos.append(np.array(p, dtype=float))
        width.append(w)
        obj.append(np.array(o, dtype=float))

    p = np.array([-0.10, 0.05, 1.00])
    above = cube + [0, 0, 0.10]
    for i in range(n_approach):
        add(p + (above - p) * i / (n_approach - 1), 0.08, cube)
    for i in range(1, n_descend + 1):
        add(above + (cube - above) * i / n_descend, 0.08, cube)
    for i in range(1, n_grasp + 1):
        add(cube, 0.08 - 0.04 * min(1.0, i / 5), cube)
    for i in range(1, n_lift + 1):
        add(cube + [0, 0, 0.01 * i], 0.04, cube + [0, 0, 0.01 * i])
    pos, width, obj = np.array(pos), np.array(width), np.array(obj)
    n = len(pos)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))  # gripper pointing down, xyzw
    grip = np.stack([width / 2, -width / 2], axis=1)
    objs = np.concatenate([obj, np.tile([0, 0, 0, 1.0], (n, 1)), obj - pos], axis=1)
    phases = ["approach"] * n_approach + ["descend"] * n_descend + ["grasp"] * n_grasp + ["lift"] * n_lift
    return {schema.EEF_POS: pos, schema.EEF_QUAT: quat, schema.GRIPPER_QPOS: grip, schema.OBJECT: objs}, phases


def _write_hdf5(path: Path, demos: list[dict[str, np.ndarray]], env_name: str = "Lift", drop: str | None = None) -> Path:
    with h5py.File(path, "w") as f:
        d = f.create_group("data")
        for i, obs in enumerate(demos):
            g = d.create_group(f"demo_{i}")
            for k, v in obs.items():
                if k != drop:
                    g.create_dataset(f"obs/{k}", data=v)
            g.create_dataset("actions", data=np.zeros((len(obs[schema.EEF_POS]), 7)))
            g.attrs["num_samples"] = len(obs[schema.EEF_POS])
        d.attrs["total"] = sum(len(o[schema.EEF_POS]) for o in demos)
        d.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": {}})
        d.attrs["task_description"] = "Lift the cube."
    return path


def test_kinematic_phases_on_a_known_trajectory(tmp_path: Path) -> None:
    obs, phases = _scripted_lift()
    path = _write_hdf5(tmp_path / "s.hdf5", [obs])
    (demo,) = list(iter_demos(path))
    labels = KinematicLabeler().label_demo(demo)
    verbs = [action_verb(s.next_action) for s in labels]
    assert all(s.parsed for s in labels)
    # labels look ahead (window=5): a step may already name the phase starting within 4 steps
    agree = np.mean([v in phases[t : t + 5] for t, v in enumerate(verbs)])
    assert agree >= 0.9, list(zip(verbs, phases, strict=True))
    assert np.mean([v == p for v, p in zip(verbs, phases, strict=True)]) >= 0.7
    # the phases come in the task's order
    first = {v: verbs.index(v) for v in ("approach", "descend", "grasp", "lift")}
    assert first["approach"] < first["descend"] < first["grasp"] < first["lift"]
    assert labels[0].condition.startswith("The gripper is open")
    assert "holding the cube in the air" in labels[-1].condition
    assert labels == KinematicLabeler().label_demo(demo)  # deterministic


def test_action_verb_maps_free_text() -> None:
    assert action_verb("Lift the cube vertically.") == "lift"
    assert action_verb("Lower the end-effector vertically to grasp the tomato.") == "descend"
    assert action_verb("Close the gripper.") == "grasp"
    assert action_verb("Nothing here") is None


def test_label_cli_writes_atomically_and_replaces(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    obs, _ = _scripted_lift()
    path = _write_hdf5(tmp_path / "s.hdf5", [obs, obs])
    assert label_main(["--data", str(path), "--labeler", "kinematic"]) == 0
    out = capsys.readouterr().out
    assert "lift" in out and "unparsed        0" in out
    first = read_labels(path, "demo_1")
    assert label_main(["--data", str(path), "--labeler", "kinematic"]) == 0
    with h5py.File(path) as f:
        g = f["data/demo_1/instructions"]
        assert set(g.keys()) == {"condition", "next_action", "parsed"}
        assert len(g["next_action"]) == len(obs[schema.EEF_POS])  # replaced, not appended
        assert g.attrs["labeler"] == KinematicLabeler.name
    assert read_labels(path, "demo_1")[1] == first[1]
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_label_cli_names_missing_eef_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    obs, _ = _scripted_lift()
    path = _write_hdf5(tmp_path / "bad.hdf5", [obs], drop=schema.EEF_QUAT)
    before = path.read_bytes()
    from guides_pl.cli import main as cli_main  # input errors: one line, exit 2 (the CLI's handler)

    assert cli_main(["label", "--data", str(path), "--labeler", "kinematic"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and schema.EEF_QUAT in err and "demo_0" in err
    assert path.read_bytes() == before  # untouched


def test_kinematic_labels_on_collected_lift_demos(lift_hdf5: Path, tmp_path: Path) -> None:
    path = tmp_path / "lift.hdf5"
    path.write_bytes(Path(lift_hdf5).read_bytes())
    assert label_main(["--data", str(path), "--labeler", "kinematic"]) == 0
    counts: Counter[str] = Counter()
    with h5py.File(path) as f:
        names = list(f["data"].keys())
    for name in names:
        cond, act, ok = read_labels(path, name)
        assert ok.all()
        verbs = [action_verb(a) for a in act]
        counts.update(verbs)
        # an expert Lift demo starts by moving to the cube and ends lifting it
        assert verbs[0] in ("approach", "align", "hold") and verbs[-1] in ("lift", "hold")
        assert "grasp" in verbs and "descend" in verbs
    assert {"approach", "descend", "grasp", "lift"} <= set(counts)


def test_directional_labels_name_where_the_object_is(tmp_path: Path) -> None:
    """The scripted approach starts at (-0.10, +0.05) from the cube: the object is forward and to
    the right until the gripper is within 1 cm on each axis; other phases keep their text."""
    obs, phases = _scripted_lift()
    (demo,) = list(iter_demos(_write_hdf5(tmp_path / "s.hdf5", [obs])))
    plain = KinematicLabeler().label_demo(demo)
    directed = KinematicLabeler(directions=True).label_demo(demo)
    assert KinematicLabeler(directions=True).name == "kinematic-v1-dir" != KinematicLabeler().name
    assert directed[0].next_action == "Approach the cube with the gripper open, moving forward and right."
    for t, (p, d) in enumerate(zip(plain, directed, strict=True)):
        rel = obs[schema.OBJECT][t, :3] - obs[schema.EEF_POS][t]
        assert action_verb(d.next_action) == action_verb(p.next_action)  # the phase is unchanged
        if action_verb(p.next_action) not in ("approach", "align") or np.all(np.abs(rel[:2]) <= 0.01):
            assert d.next_action == p.next_action, t
        else:
            assert ("forward" in d.next_action) == (rel[0] > 0.01) and ("right" in d.next_action) == (rel[1] < -0.01)
    assert kinematic_labeler_from_name("kinematic-v1-dir").label_demo(demo) == directed
    assert kinematic_labeler_from_name("kinematic-v1").label_demo(demo) == plain
    with pytest.raises(ValueError, match="not a kinematic labeler"):
        kinematic_labeler_from_name("vlm:qwen")
