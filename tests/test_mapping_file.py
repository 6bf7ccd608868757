"""The one YAML/JSON mapping reader (`guides_pl.mapping_file`) behind `--options`, evaluate's
per-checkpoint options files and Reflector configs: one-line errors naming the file."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from guides_pl.mapping_file import MappingFileError, read_mapping


def test_a_mapping_is_read_from_yaml_json_or_an_empty_file(tmp_path: Path) -> None:
    (tmp_path / "a.yaml").write_text("source: fixed\ntau_sim: 0.9\n")
    (tmp_path / "b.json").write_text('{"source": "random", "dataset": ["x.hdf5"]}')
    (tmp_path / "c.yml").write_text("")
    assert read_mapping(tmp_path / "a.yaml") == {"source": "fixed", "tau_sim": 0.9}
    assert read_mapping(tmp_path / "b.json") == {"source": "random", "dataset": ["x.hdf5"]}
    assert read_mapping(tmp_path / "c.yml") == {}


@pytest.mark.parametrize("text, says", [
    ("source: [unclosed\n", "not valid YAML/JSON"),
    ("- 1\n- 2\n", "expected a mapping of Reflector fields, got list"),
    (b"\xff\xfe\x00bad", "cannot read the file"),
])
def test_bad_files_are_one_line_naming_the_file(tmp_path: Path, text: str | bytes, says: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(MappingFileError, match=says) as err:
        read_mapping(path, what="Reflector fields")
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)
    with pytest.raises(MappingFileError, match=r"^--options x: no such file"):
        read_mapping(tmp_path / "missing.yaml", where="--options x")


def test_every_reader_goes_through_it(tmp_path: Path) -> None:
    """A malformed Reflector config was a yaml.YAMLError traceback with no file name; it is one
    ValueError line naming the file now, as `--options` and evaluate's options files are."""
    from guides_pl.evaluation.evaluate_checks import EvaluateError, row_args
    from guides_pl.experiments.policy_options import read_options
    from guides_pl.reflector.loop import ReflectorConfig

    bad = tmp_path / "bad.yaml"
    bad.write_text("store: [unclosed\n")
    with pytest.raises(ValueError, match=rf"^{bad} \(Reflector config\): not valid YAML/JSON") as err:
        ReflectorConfig.load(bad)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=rf"^--options {bad}: not valid YAML/JSON"):
        read_options(str(bad))
    with pytest.raises(EvaluateError, match=rf"^{bad}: not valid YAML/JSON"):
        row_args(argparse.Namespace(), str(bad))
    good = tmp_path / "refl.yaml"
    good.write_text(f"store: {tmp_path / 'm.sqlite'}\ntau: 0.8\n")
    assert ReflectorConfig.load(good).tau == 0.8
