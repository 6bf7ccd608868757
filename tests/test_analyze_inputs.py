"""`guides-pl analyze headline|sweep|agreement` on hand-edited JSON (issue 33.6) and writing all
outputs together (33.7): one line naming the file and the field, exit 2, nothing written; a writer
that fails leaves no `.json` without its `.md` and `.png`."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from guides_pl.cli import main
from guides_pl.experiments.experiment_report import wilson_interval


def _row(arm: str, successes: int, episodes: int = 20, **extra) -> dict:
    return {"arm": arm, "successes": successes, "episodes": episodes, "success_rate": successes / episodes,
            "success_ci95": list(wilson_interval(successes, episodes)), "epochs": 5, **extra}


def _report() -> dict:
    return {"name": "lift", "seeds": [0], "rows": [
        _row("base", 5), _row("control", 8), _row("guides", 12),
        _row("oracle_p0", 15, rollout={"source": "expert_oracle", "corrupt_p": 0.0}),
        _row("oracle_p5", 9, rollout={"source": "expert_oracle", "corrupt_p": 0.5})]}


def _write(path: Path, doc) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def _run(capsys, *argv: str) -> tuple[int, list[str]]:
    rc = main(["analyze", *argv])
    return rc, capsys.readouterr().err.strip().splitlines()


def _edit(doc: dict, path: list, value) -> dict:
    doc = copy.deepcopy(doc)
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


RESULTS_EDITS = [  # (where, new value, the field the message names)
    (["rows", 1], "control", "rows[1]"),
    (["rows", 2], None, "rows[2]"),
    (["rows", 2, "successes"], KeyError, "rows[2].successes"),
    (["rows", 2, "successes"], "12", "rows[2].successes"),
    (["rows", 1, "episodes"], "20", "rows[1].episodes"),
    (["rows", 2, "success_ci95"], None, "rows[2].success_ci95"),
    (["rows", 2, "success_ci95"], [0.1], "rows[2].success_ci95"),
    (["rows", 2, "success_ci95"], [None, 0.5], "rows[2].success_ci95"),
    (["rows", 2, "success_rate"], "0.6", "rows[2].success_rate"),
    (["rows", 0, "arm"], 3, "rows[0].arm"),
    (["rows", 3, "rollout"], "expert_oracle", "rows[3].rollout"),
    (["rows", 3, "rollout", "corrupt_p"], "half", "rows[3].rollout.corrupt_p"),
    (["rows", 2, "outcomes"], {"0": {"1": "yes"}}, "rows[2].outcomes.0.1"),
    (["rows", 2, "seeds"], ["a"], "rows[2].seeds"),
    (["rows"], {"a": 1}, "rows"),
    (["seeds"], "0", "seeds"),
]


@pytest.mark.parametrize("command", ["headline", "sweep"])
@pytest.mark.parametrize("where, value, field", RESULTS_EDITS, ids=[e[2] + ":" + repr(e[1])[:12] for e in RESULTS_EDITS])
def test_hand_edited_results_are_one_line_naming_file_and_field(tmp_path, capsys, command, where, value, field):
    path = _write(tmp_path / "exp" / "results.json", _edit(_report(), where, value))
    out = tmp_path / "out" / command
    rc, err = _run(capsys, command, str(path), "--out", str(out))
    assert rc == 2 and len(err) == 1, err
    assert str(path) in err[0] and field in err[0], err
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


@pytest.mark.parametrize("doc", ["[1, 2]", '"rows"', "{\"rows\": 3}", "\udcff".encode("utf-8", "surrogateescape").decode("latin-1")])
def test_results_that_are_not_an_experiments_are_refused(tmp_path, capsys, doc):
    path = _write(tmp_path / "results.json", doc)
    rc, err = _run(capsys, "headline", str(path), "--out", str(tmp_path / "o" / "h"))
    assert rc == 2 and len(err) == 1 and str(path) in err[0]


def test_a_rollouts_json_beside_the_results_is_checked_too(tmp_path, capsys):
    """The paired comparisons read `<arm>/seed_<s>/rollouts.json`: a bad one names itself."""
    path = _write(tmp_path / "exp" / "results.json", _report())
    beside = _write(tmp_path / "exp" / "guides" / "seed_0" / "rollouts.json", {"episodes": [{"seed": "0", "success": True}]})
    rc, err = _run(capsys, "headline", str(path), "--out", str(tmp_path / "o" / "h"))
    assert rc == 2 and len(err) == 1 and str(beside) in err[0] and "episodes[0].seed" in err[0]


AGREEMENT_EDITS = [
    ({"episodes": "x"}, "episodes"),
    ({"episodes": [3]}, "episodes[0]"),
    ({"episodes": [{"seed": 0, "success": "no", "steps": {"instruction": ["a"], "oracle": ["a"]}}]}, "episodes[0].success"),
    ({"episodes": [{"seed": 0, "steps": {"instruction": ["a", "b"], "oracle": ["a"]}}]}, "episodes[0].steps"),
    ({"episodes": [{"seed": 0, "steps": {"instruction": "Grasp.", "oracle": ["a"]}}]}, "episodes[0].steps.instruction"),
    ({"episodes": [{"seed": 0, "steps": {"instruction": [1], "oracle": ["a"]}}]}, "episodes[0].steps.instruction"),
    ({"episodes": [{"seed": 0, "steps": [1, 2]}]}, "episodes[0].steps"),
    ([1, 2], "(top level)"),
]


@pytest.mark.parametrize("doc, field", AGREEMENT_EDITS, ids=[f for _, f in AGREEMENT_EDITS])
def test_hand_edited_rollouts_for_agreement_name_file_and_field(tmp_path, capsys, doc, field):
    """Before: "zip() argument 2 is shorter than argument 1" or an AttributeError traceback."""
    path = _write(tmp_path / "rollouts.json", doc)
    rc, err = _run(capsys, "agreement", str(path), "--out", str(tmp_path / "o" / "agr"))
    assert rc == 2 and len(err) == 1 and str(path) in err[0] and field in err[0], err
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ 33.7: written together


def test_a_null_interval_writes_nothing_at_all(tmp_path, capsys):
    """The issue's case: before, headline.json was written, then the .md crashed on the null."""
    path = _write(tmp_path / "exp" / "results.json", _edit(_report(), ["rows", 2, "success_ci95"], None))
    rc, _ = _run(capsys, "headline", str(path), "--out", str(tmp_path / "out" / "headline"))
    assert rc == 2 and not (tmp_path / "out" / "headline.json").exists()


def test_a_failing_last_writer_leaves_no_new_output_and_no_staging(tmp_path, capsys):
    """The .png cannot be written (a folder is in its place): the .json and .md are not written
    either, the older outputs stay byte for byte, and no staging folder is left."""
    path = _write(tmp_path / "exp" / "results.json", _report())
    out = tmp_path / "out"
    out.mkdir()
    (out / "headline.png").mkdir()  # the figure's writer fails here
    (out / "headline.md").write_text("old table\n")
    rc, err = _run(capsys, "headline", str(path), "--out", str(out / "headline"))
    assert rc == 2 and len(err) == 1 and "headline.png" in err[0]
    assert not (out / "headline.json").exists() and (out / "headline.md").read_text() == "old table\n"
    assert sorted(p.name for p in out.iterdir()) == ["headline.md", "headline.png"]
    (out / "headline.png").rmdir()
    assert _run(capsys, "headline", str(path), "--out", str(out / "headline"))[0] == 0
    assert sorted(p.name for p in out.iterdir()) == ["headline.json", "headline.md", "headline.png"]
    assert _run(capsys, "sweep", str(path), "--out", str(out / "sweep"))[0] == 0
    assert {"sweep.json", "sweep.md", "sweep.png"} <= {p.name for p in out.iterdir()}


# ------------------------------------------------------------------ fuzz

_json = st.recursive(st.none() | st.booleans() | st.integers(-3, 30) | st.floats(allow_nan=False) | st.text(max_size=6),
                     lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=8), kids, max_size=3),
                     max_leaves=8)
_fields = st.sampled_from(["arm", "successes", "episodes", "success_rate", "success_ci95", "epochs", "rollout",
                           "guidance_stats", "seeds", "outcomes"])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(row=st.integers(0, 4), field=_fields, value=_json, command=st.sampled_from(["headline", "sweep"]))
def test_fuzz_results_fields_succeed_or_fail_in_one_line(tmp_path_factory, capsys, row, field, value, command):
    """Fuzz: any value in any field of any row: exit 0 with every output, or exit 2 with one line
    naming the file; never a traceback, never some outputs without the others."""
    tmp = tmp_path_factory.mktemp("fuzz")
    path = _write(tmp / "exp" / "results.json", _edit(_report(), ["rows", row, field], value))
    rc, err = _run(capsys, command, str(path), "--out", str(tmp / "out" / command))
    written = sorted(p.name for p in (tmp / "out").iterdir()) if (tmp / "out").exists() else []
    if rc == 0:
        assert written == [f"{command}.json", f"{command}.md", f"{command}.png"]
    else:
        assert rc == 2 and len(err) == 1 and str(path) in err[0] and written == [], err


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=st.dictionaries(st.sampled_from(["episodes", "summary"]),
                           st.lists(st.dictionaries(st.sampled_from(["seed", "success", "steps"]), _json, max_size=3)
                                    | st.fixed_dictionaries({"seed": st.integers(0, 3), "steps": st.fixed_dictionaries(
                                        {"instruction": st.lists(st.sampled_from(["Grasp the cube.", "Lift it."]), max_size=3),
                                         "oracle": st.lists(st.sampled_from(["Grasp the cube.", "Lift it."]), max_size=3)})}),
                                    max_size=3) | _json, max_size=2))
def test_fuzz_agreement_rollouts_succeed_or_fail_in_one_line(tmp_path_factory, capsys, doc):
    tmp = tmp_path_factory.mktemp("fuzz")
    path = _write(tmp / "rollouts.json", doc)
    rc, err = _run(capsys, "agreement", str(path), "--out", str(tmp / "out" / "agr"))
    if rc != 0:
        assert rc == 2 and len(err) == 1 and str(path) in err[0], err
