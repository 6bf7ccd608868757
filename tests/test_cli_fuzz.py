"""Fuzzing the CLI entry points with crafted files (hypothesis): every input ends either in
success or in one clean `error:` line naming the file and exit code 2, never a traceback, and a
refused input file is left byte-identical.

* `label` on random robomimic files with 0-3 defects from `hdf5_defects` (and on random bytes):
  a label run that succeeds leaves a file `fit`'s validator accepts; a harmful defect is refused.
* `evaluate --ckpt` on crafted checkpoints: random bytes, a real checkpoint cut at any offset,
  `torch.save` of odd objects, pickle payloads; it never rolls anything out nor writes a result.
* `memory stats` on crafted execution-log files."""

from __future__ import annotations

import hashlib
import io
import os
import sqlite3
from pathlib import Path

import pytest
import torch
from hdf5_defects import OK, build, defects, specs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from payloads import Payload

from guides_pl.cli import main
from guides_pl.data import DatasetError, validate_file

FUZZ = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""


def _clean_failure(err: str, path: Path | str) -> None:
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(path) in lines[0], lines[0]


@FUZZ
@given(spec=specs.filter(lambda s: not s.image and not s.instructions), steps=defects)
def test_label_on_any_file_succeeds_cleanly_or_fails_in_one_line(tmp_path_factory, capsys, spec, steps) -> None:
    directory = tmp_path_factory.getbasetemp() / "label_fuzz"
    directory.mkdir(exist_ok=True)
    path, verdicts = build(directory, spec, steps)
    harmful = [v for _, v in verdicts if isinstance(v, tuple)]
    before = _sha(path)
    try:
        rc = main(["label", "--data", str(path)])
        captured = capsys.readouterr()
        if rc == 0:
            assert not harmful, f"label accepted defects {harmful}"
            validate_file(path, with_instructions=True)  # what `fit` will check
        else:
            assert rc == 2
            _clean_failure(captured.err, path)
            assert _sha(path) == before
            assert harmful or any(v not in (None, OK) for _, v in verdicts), captured.err
    finally:
        path.unlink()


@FUZZ
@given(data=st.binary(max_size=2048))
def test_label_on_random_bytes(tmp_path_factory, capsys, data: bytes) -> None:
    path = tmp_path_factory.getbasetemp() / "random.hdf5"
    path.write_bytes(data)
    assert main(["label", "--data", str(path)]) == 2
    _clean_failure(capsys.readouterr().err, path)
    assert path.read_bytes() == data


@pytest.fixture(scope="module")
def real_ckpt_bytes() -> bytes:
    buf = io.BytesIO()
    torch.save({"guides_pl": {"kind": "base-policy", "architecture": "bc_transformer"},
                "state_dict": {"w": torch.arange(64.0)}, "hyper_parameters": {"lr": 1e-4}}, buf)
    return buf.getvalue()


_odd_objects = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8) | st.just(torch.zeros(2)),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)
crafted = st.one_of(
    st.tuples(st.just("random"), st.binary(max_size=4096)),
    st.tuples(st.just("cut"), st.floats(0.0, 0.999)),
    st.tuples(st.just("object"), _odd_objects),
    st.tuples(st.just("payload"), st.sampled_from(["hyper_parameters", "state_dict", "top"])),
)


@FUZZ
@given(case=crafted)
def test_evaluate_on_any_crafted_checkpoint_fails_in_one_line(tmp_path_factory, capsys, real_ckpt_bytes, case) -> None:
    root = tmp_path_factory.getbasetemp() / "evaluate_fuzz"
    root.mkdir(exist_ok=True)
    ckpt, out, marker = root / "model.ckpt", root / "out", root / "MARKER"
    kind, arg = case
    if kind == "random":
        ckpt.write_bytes(arg)
    elif kind == "cut":
        ckpt.write_bytes(real_ckpt_bytes[: int(arg * len(real_ckpt_bytes))])
    elif kind == "object":
        torch.save(arg, ckpt)
    else:
        doc = {"guides_pl": {"kind": "base-policy"}, "state_dict": {}}
        doc[arg] = Payload(marker)
        torch.save(doc, ckpt)
    rc = main(["evaluate", "--ckpt", str(ckpt), "--episodes", "1", "--workers", "0", "--out", str(out)])
    assert rc == 2
    _clean_failure(capsys.readouterr().err, ckpt)
    assert not out.exists() and not marker.exists()


@FUZZ
@given(data=st.binary(min_size=1, max_size=4096), sqlite_foreign=st.booleans())
def test_memory_stats_on_any_crafted_store_fails_in_one_line(tmp_path_factory, capsys, data: bytes,
                                                              sqlite_foreign: bool) -> None:
    path = tmp_path_factory.getbasetemp() / f"store#{os.getpid()}.sqlite"
    path.unlink(missing_ok=True)
    if sqlite_foreign:
        conn = sqlite3.connect(path)
        conn.execute("CREATE TABLE t (x BLOB)")
        conn.execute("INSERT INTO t VALUES (?)", (data,))
        conn.commit()
        conn.close()
    else:
        path.write_bytes(b"not sqlite" + data)
    before = _sha(path)
    rc = main(["memory", "stats", "--store", str(path), "--embedder", "hashing"])
    assert rc != 0
    _clean_failure(capsys.readouterr().err, path)
    assert _sha(path) == before


def test_the_fuzzer_s_label_property_on_a_clean_file(tmp_path: Path) -> None:
    from hdf5_defects import Spec

    spec = Spec(lengths=(4, 3), object_dim=2, dtype="float32", image=False, masks=True, next_obs=True,
                description=True, instructions=False)
    path, _ = build(tmp_path, spec, [])
    assert main(["label", "--data", str(path)]) == 0
    validate_file(path, with_instructions=True)
    with pytest.raises(DatasetError):
        validate_file(tmp_path / "missing.hdf5")
