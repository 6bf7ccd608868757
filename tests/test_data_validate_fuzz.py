"""Fuzzing the HDF5 schema validator (hypothesis): random robomimic files with random defects.

Each example writes a small valid robomimic-layout file, applies 0-3 defects from
`hdf5_defects` and runs `validate_file`. Every defect knows its verdict: a benign one (extra
attributes, missing masks, optional groups dropped, odd demo names, ...) must still be accepted; a
harmful one (missing group/key, inconsistent lengths, NaN/Inf, wrong image dtype/shape, ...) must
raise `DatasetError` at one of the injected locations. Nothing else may escape, and the file's
bytes and mtime must not change. Examples the fuzzer found are kept below as explicit tests.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

import pytest
from hdf5_defects import DEFECTS, IMAGE, OK, Spec, Verdict, build, defects, specs
from hypothesis import HealthCheck, event, given, settings

from guides_pl.data import DatasetError, validate_file


def fingerprint(path: Path) -> tuple[str, int]:
    return hashlib.sha256(path.read_bytes()).hexdigest(), os.stat(path).st_mtime_ns


def names(err: DatasetError, demo: str | None, text: str) -> bool:
    """Whether `err` points at an injected defect: its demo (None: any) and key (`text` ending in
    "/": a key under it; an error without a key must say `text`)."""
    if demo is not None and err.demo != demo:
        return False
    if err.key is None:
        return text in str(err)
    return err.key == text or (text.endswith("/") and err.key.startswith(text))


def check(path: Path, spec: Spec, verdicts: list[Verdict]) -> DatasetError | None:
    """Validate `path`; assert the verdicts' contract; return the error raised, if any."""
    bad = [v for v in verdicts if isinstance(v, tuple)]
    before = fingerprint(path)
    try:  # any exception but DatasetError propagates and fails the test
        validate_file(path, rgb_keys=[IMAGE] if spec.image else (), with_instructions=spec.instructions)
    except DatasetError as err:
        msg = str(err)
        assert bad, f"a valid file was rejected: {msg}"
        assert err.file == str(path) and msg.startswith(str(path)) and "\n" not in msg, msg
        if err.demo is not None:
            assert f"data/{err.demo}" in msg, msg
        if err.key is not None:
            assert err.key in msg, msg
        assert any(names(err, demo, text) for demo, text in bad), (msg, bad)
        assert str(pickle.loads(pickle.dumps(err))) == msg
        return err
    finally:
        assert fingerprint(path) == before, "validating modified the file"
    assert not bad, f"defects {bad} were accepted"
    return None


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=specs, steps=defects)
def test_validator_accepts_valid_files_and_names_every_defect(tmp_path_factory: pytest.TempPathFactory,
                                                              spec: Spec, steps: list[tuple[str, int, int]]) -> None:
    directory = tmp_path_factory.getbasetemp() / "validate_fuzz"
    directory.mkdir(exist_ok=True)
    path, verdicts = build(directory, spec, steps)
    for name, v in verdicts:  # `--hypothesis-show-statistics` shows how often each defect was applied
        event(f"{name}: {'not applicable' if v is None else 'applied'}")
    try:
        check(path, spec, [v for _, v in verdicts])
    finally:
        path.unlink()


FULL = Spec(lengths=(3, 2, 4), object_dim=2, dtype="float64", image=True, masks=True, next_obs=True,
            description=True, instructions=True)


@pytest.mark.parametrize("name", sorted(DEFECTS))
def test_every_defect_alone(tmp_path: Path, name: str) -> None:
    """Each defect, with each of its variants, on a file where all of them apply."""
    for c in range(8):
        path, [(_, verdict)] = build(tmp_path, FULL, [(name, c % 3, c)])
        assert verdict is not None, f"{name} does not apply to {FULL}"
        err = check(path, FULL, [verdict])
        assert (err is None) == (verdict == OK)


# -- examples the fuzzer found (each raised something other than DatasetError before the fix) -------
FOUND = {
    "num_samples_not_an_integer": ("bad_num_samples", 0, 0),
    "actions_is_a_group": ("key_is_group", 0, 0),
    "obs_key_is_a_group": ("key_is_group", 0, 1),
    "mask_is_a_dataset": ("mask_not_group", 0, 0),
    "mask_entry_is_a_group": ("mask_bad", 0, 3),
    "mask_names_not_utf8": ("mask_bad", 0, 1),
    "env_args_not_utf8": ("env_args_bad", 0, 4),
    "task_description_not_utf8": ("description_bad", 0, 0),
    "dangling_demo_link": ("dangling_link", 0, 0),
    "complex_low_dim_accepted": ("not_numeric", 0, 1),
    "superscript_digit_demo_name": ("rename", 0, 2),
    "obs_key_null_dataspace": ("wrong_length", 0, 3),
    "instructions_is_a_dataset": ("instructions_bad", 0, 1),
    "instructions_key_is_a_group": ("instructions_bad", 0, 3),
}


@pytest.mark.parametrize("case", sorted(FOUND))
def test_fuzzer_found_examples(tmp_path: Path, case: str) -> None:
    path, [(_, verdict)] = build(tmp_path, FULL, [FOUND[case]])
    assert verdict is not None, "the defect did not apply"
    err = check(path, FULL, [verdict])
    assert (err is None) == (verdict == OK)
