"""`guides-pl object-keys` on bad files (issue 33.6): one line naming the file and the field, exit
2, the file untouched; before, good messages came as ValueError tracebacks and a bad file named
nothing (KeyError 'env_name', IndexError)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from hdf5_defects import build, defects, specs
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from guides_pl.cli import main


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _run(capsys, *argv: str) -> tuple[int, list[str]]:
    rc = main(["object-keys", *argv])
    return rc, capsys.readouterr().err.strip().splitlines()


def _edited(src: Path, dst: Path, edit) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def _set_env_args(value):
    def edit(f):
        f["data"].attrs["env_args"] = value
    return edit


def _replace(key, value):
    def edit(f):
        del f[key]
        if value is not None:
            f[key] = value
    return edit


CASES = {
    "no env_args": (lambda f: f["data"].attrs.__delitem__("env_args"), "data/@env_args"),
    "env_args not JSON": (_set_env_args("{bad"), "data/@env_args is not JSON"),
    "env_args a list": (_set_env_args("[1, 2]"), "data/@env_args: expected a mapping with an 'env_name'"),
    "no env_name": (_set_env_args(json.dumps({"type": 1, "env_kwargs": {}})), "'env_name'"),
    "unknown env": (_set_env_args(json.dumps({"env_name": "NoSuchEnv", "type": 1, "env_kwargs": {}})),
                    "data/@env_args: cannot build its env"),
    "object missing": (_replace("data/demo_0/obs/object", None), "data/demo_0/obs/object is missing"),
    "object 1-D": (_replace("data/demo_0/obs/object", np.zeros(5)), "data/demo_0/obs/object: expected numbers"),
    "object text": (_replace("data/demo_0/obs/object", np.array([[b"a"]])), "data/demo_0/obs/object: expected numbers"),
    "next_obs other width": (_replace("data/demo_0/next_obs/object", np.zeros((3, 4))), "data/demo_0/next_obs/object 4"),
    "demo not a group": (lambda f: f["data"].create_dataset("demo_99", data=[1]), "data/demo_99 is not a demo group"),
    "no demos": (lambda f: [f["data"].__delitem__(d) for d in list(f["data"])], "data holds no demos"),
    "object too narrow": (lambda f: [_replace(f"data/{d}/{g}/object", f[f"data/{d}/{g}/object"][:, :4])(f)
                                     for d in f["data"] for g in ("obs", "next_obs")], "has 4 values per step"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_files_are_one_line_naming_file_and_field(lift_hdf5, tmp_path, capsys, case):
    edit, says = CASES[case]
    path = _edited(lift_hdf5, tmp_path / "demos.hdf5", edit)
    before = _sha(path)
    rc, err = _run(capsys, "--data", str(path))
    assert rc == 2 and len(err) == 1 and str(path) in err[0] and says in err[0], err
    assert _sha(path) == before


def test_an_unknown_key_and_a_missing_file_are_one_line(lift_hdf5, tmp_path, capsys):
    path = tmp_path / "demos.hdf5"
    shutil.copy(lift_hdf5, path)
    rc, err = _run(capsys, "--data", str(path), "--keys", "cube_pos", "teapot_pos")
    assert rc == 2 and len(err) == 1 and str(path) in err[0] and "no object observable ['teapot_pos']" in err[0]
    rc, err = _run(capsys, "--data", str(tmp_path / "missing.hdf5"))
    assert rc == 2 and len(err) == 1 and "missing.hdf5: no such file" in err[0]


FUZZ = settings(max_examples=30, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@FUZZ
@given(data=st.binary(max_size=1024))
def test_fuzz_random_bytes(tmp_path_factory, capsys, data):
    path = tmp_path_factory.getbasetemp() / "random.hdf5"
    path.write_bytes(data)
    rc, err = _run(capsys, "--data", str(path))
    assert rc == 2 and len(err) == 1 and str(path) in err[0], err
    assert path.read_bytes() == data


@FUZZ
@given(spec=specs, steps=defects)
def test_fuzz_crafted_files_succeed_or_fail_in_one_line(tmp_path_factory, capsys, spec, steps):
    """Fuzz: random robomimic files with 0-3 defects (their `object` is not Lift's 10 values, so
    a file that gets as far as the env is refused for its width): one line, the file untouched."""
    directory = tmp_path_factory.getbasetemp() / "object_keys_fuzz"
    directory.mkdir(exist_ok=True)
    try:
        path, _ = build(directory, spec, steps)
    except ValueError:  # two defects the builder cannot stack (e.g. not_numeric twice on one key)
        assume(False)
    before = _sha(path)
    try:
        rc, err = _run(capsys, "--data", str(path))
        assert rc == 2 and len(err) == 1 and str(path) in err[0], err
        assert _sha(path) == before
    finally:
        path.unlink()
