"""`guides-pl reflector frames` on real collected Lift demos (labeled with directions) and the
shipped tiny Lift Instructor: the counts add up, the arms' examples are of their kind, the loop's
arm names its diagnosis backend, the JSON is written, bad arguments exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guides_pl.experiments.reflector_cli import main as reflector_main
from guides_pl.instructor.inference import Instructor
from guides_pl.reflector.embed import HashingEmbedder
from guides_pl.reflector.frames import ARMS, format_frames, measure_frames, training_pool

INSTRUCTOR = Path(__file__).parents[1] / "model_zoo" / "files" / "lift-instructor-tiny.tar.gz"


@pytest.fixture(scope="module")
def labeled(lift_hdf5_images_dir_labeled: Path) -> Path:
    return lift_hdf5_images_dir_labeled


def test_measure_frames_counts_add_up(labeled: Path) -> None:
    inst = Instructor.from_pretrained(INSTRUCTOR, cache_size=0)
    res = measure_frames(inst, [labeled], k=2, max_frames=24, embedder=HashingEmbedder())
    assert res["frames"] == res["alone_right"] + res["alone_wrong"] > 0
    assert res["pool_pairs"] == len(training_pool([labeled])) > 0
    assert "template" in res["diagnosis_by"]
    for arm in ARMS:
        wrong, right = res["arms"][arm]["alone_wrong"], res["arms"][arm]["alone_right"]
        assert wrong["n"] <= res["alone_wrong"] and right["n"] <= res["alone_right"]
        for s in (wrong, right):
            for key in ("parsed_after", "right_after", "followed", "changed"):
                assert s[key] is None or 0.0 <= s[key] <= 1.0
    # an oracle-right example's verb is the label's: following it and being right are the same event
    for s in res["arms"]["right"].values():
        assert s["right_after"] == s["followed"]
    # a wrong example's verb is never the label's: following it and being right exclude each other
    for s in res["arms"]["wrong"].values():
        if s["n"]:
            assert s["right_after"] + s["followed"] <= 1.0 + 1e-9
    table = format_frames(res)
    assert table.count("\n| ") == 1 + 7 and f"{res['frames']} held-out frames" in table


def test_cli_writes_json_and_refuses_bad_arguments(labeled: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "frames.json"
    assert reflector_main(["frames", "--instructor", str(INSTRUCTOR), "--data", str(labeled), "--max-frames", "8",
                           "--embedder", "hashing", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["frames"] == 8 and set(res["arms"]) == set(ARMS) and res["embedder"] == "hashing"
    assert reflector_main(["frames", "--instructor", str(INSTRUCTOR), "--data", str(labeled), "--k", "0"]) == 2
    assert "--k must be >= 1" in capsys.readouterr().err
    assert reflector_main(["frames", "--instructor", str(INSTRUCTOR), "--data", str(tmp_path / "none.hdf5")]) == 2
    assert "none.hdf5" in capsys.readouterr().err
