"""`guides-pl reflector calibrate --batch-size 0 / --stride 0 / --max-frames 0` (issue 33.6): refused
in one line, exit 2, before the Instructor loads; before, a table of NaN and exit 0."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from guides_pl.cli import main
from guides_pl.reflector.calibrate import held_out_frames, resolve_tau, score_frames


@pytest.fixture(scope="module")
def labeled(lift_hdf5: Path, tmp_path_factory) -> Path:
    from guides_pl.instructor.label_cli import main as label_main

    path = tmp_path_factory.mktemp("calib_args") / "lift_labeled.hdf5"
    shutil.copy(lift_hdf5, path)
    assert label_main(["--data", str(path)]) == 0
    return path


@pytest.mark.parametrize("flag", ["--batch-size", "--stride", "--max-frames"])
@pytest.mark.parametrize("value", ["0", "-2"])
def test_zero_or_negative_counts_are_one_line_exit_2(labeled, tmp_path, capsys, flag, value):
    out = tmp_path / "tau.json"
    rc = main(["reflector", "calibrate", "--instructor", str(tmp_path / "no_instructor"), "--data", str(labeled),
               "--camera", "none", flag, value, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"{flag} must be >= 1, got {value}" in err[0], err
    assert not out.exists()


def test_the_library_refuses_them_too(labeled):
    assert len(held_out_frames([labeled], camera=None, max_frames=3)) == 3
    for kwargs in ({"stride": 0}, {"max_frames": 0}, {"stride": "2"}, {"max_frames": 1.5}):
        with pytest.raises(ValueError, match="must be a whole number >= 1"):
            held_out_frames([labeled], camera=None, **kwargs)
    with pytest.raises(ValueError, match="batch_size must be a whole number >= 1"):
        score_frames(object(), held_out_frames([labeled], camera=None, max_frames=2), batch_size=0)
    with pytest.raises(ValueError, match="no frames to score"):
        score_frames(object(), [])


def test_a_reflector_config_tau_spec_names_its_file(labeled):
    with pytest.raises(ValueError, match=r"refl\.yaml: tau: stride must be a whole number >= 1, got 0"):
        resolve_tau({"quantile": 0.2, "data": [str(labeled)], "stride": 0, "camera": None}, object(), source="refl.yaml")
    with pytest.raises(ValueError, match=r"refl\.yaml: tau\.quantile must be a number in \[0, 1\], got 'a'"):
        resolve_tau({"quantile": "a", "data": [str(labeled)]}, object(), source="refl.yaml")


# ------------------------------------------------------------------ fuzz: the --data files

import hashlib  # noqa: E402

from hdf5_defects import build, defects, specs  # noqa: E402
from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

FUZZ = settings(max_examples=30, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _calibrate_fails_in_one_line(capsys, path: Path, instructor: Path) -> None:
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    rc = main(["reflector", "calibrate", "--instructor", str(instructor), "--data", str(path), "--camera", "none"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "error:" in err[0], err
    # the file is named, or it passed and the (missing) Instructor is what is refused
    assert str(path) in err[0] or f"Instructor not found: {instructor}" in err[0], err
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before


@FUZZ
@given(data=st.binary(max_size=1024))
def test_fuzz_calibrate_on_random_bytes(tmp_path_factory, capsys, data):
    """Before: "Unable to synchronously open file (file signature not found)", naming no file."""
    path = tmp_path_factory.getbasetemp() / "random_calib.hdf5"
    path.write_bytes(data)
    _calibrate_fails_in_one_line(capsys, path, tmp_path_factory.getbasetemp() / "no_instructor")


@FUZZ
@given(spec=specs, steps=defects)
def test_fuzz_calibrate_on_crafted_files(tmp_path_factory, capsys, spec, steps):
    """Random robomimic files with 0-3 defects (labels or not; before, a file without
    `instructions/parsed` was a KeyError traceback)."""
    directory = tmp_path_factory.getbasetemp() / "calib_fuzz"
    directory.mkdir(exist_ok=True)
    try:
        path, _ = build(directory, spec, steps)
    except ValueError:  # two defects the builder cannot stack (e.g. not_numeric twice on one key)
        assume(False)
    try:
        _calibrate_fails_in_one_line(capsys, path, tmp_path_factory.getbasetemp() / "no_instructor")
    finally:
        path.unlink()
