"""`guides-pl analyze agreement`: the on-policy confusion of phase verbs between the instruction
the policy got and the expert oracle's label, from rollouts.json step records."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guides_pl.experiments.agreement import agreement_table, load_steps
from guides_pl.experiments.analyze_cli import main

LIFT = "Lift the red cube vertically."
GRASP = "Grasp the red cube by closing the gripper."
RETREAT = "Retreat away from the red cube."


def _rollouts(path: Path, episodes: list[dict]) -> Path:
    path.write_text(json.dumps({"summary": {}, "episodes": episodes}))
    return path


def test_confusion_rows_are_the_oracle_and_columns_the_instruction(tmp_path: Path, capsys) -> None:
    a = _rollouts(tmp_path / "a.json", [
        {"seed": 0, "success": True, "steps": {"t": [0, 10, 20], "instruction": [GRASP, GRASP, LIFT],
                                               "oracle": [GRASP, LIFT, LIFT], "agree": [True, False, True]}},
        {"seed": 1, "success": False, "steps": {"t": [0, 10], "instruction": [GRASP, "something else"],
                                                "oracle": [GRASP, RETREAT], "agree": [True, False]}},
    ])
    b = _rollouts(tmp_path / "b.json", [
        {"seed": 0, "success": False, "steps": {"t": [0], "instruction": [RETREAT], "oracle": [RETREAT],
                                                "agree": [True]}},
        {"seed": 1, "success": False, "steps": None},  # an episode without records is left out
    ])
    table = agreement_table(load_steps([a, b]))
    assert table["steps"] == 6 and table["episodes"] == 3 and table["failed"] == 2
    assert table["confusion"]["lift"]["grasp"] == 1 and table["confusion"]["grasp"]["lift"] == 0
    assert table["confusion"]["retreat"]["(none)"] == 1
    assert table["agreement"] == pytest.approx(4 / 6)
    assert table["recall"]["lift"] == pytest.approx(0.5)
    assert table["failed_last_instruction"] == {"(none)": 1, "retreat": 1}
    assert main(["agreement", str(a), str(b), "--out", str(tmp_path / "out" / "agr")]) == 0
    assert "| **lift** |" in (tmp_path / "out" / "agr.md").read_text()
    assert json.loads((tmp_path / "out" / "agr.json").read_text())["steps"] == 6


def test_a_rollouts_file_without_step_records_is_an_error_naming_it(tmp_path: Path, capsys) -> None:
    bare = _rollouts(tmp_path / "random.json", [{"seed": 0, "success": True, "steps": None}])
    assert main(["agreement", str(bare)]) == 2
    err = capsys.readouterr().err
    assert "random.json" in err and "episodes[].steps" in err
    assert main(["agreement", str(tmp_path / "missing.json")]) == 2
    assert "no such rollouts file" in capsys.readouterr().err
