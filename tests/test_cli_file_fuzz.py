"""Every subcommand that reads a file or a config meets arbitrary bytes with one line and a
non-zero exit, never a traceback (issue 33: "a fuzz test per command that takes a file or a
config, so the next new subcommand inherits the same floor").

A new entry in `guides_pl.cli.COMMANDS` fails `test_every_command_is_classified` until it is
listed here: with the file arguments it takes, or among the commands that read no file."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from guides_pl.cli import COMMANDS, LIGHTNING_COMMANDS
from guides_pl.cli import main as cli_main

# command -> argv with {F} for the crafted file and {D} for a fresh output folder
FILE_ARGS: dict[str, list[str]] = {
    "fit": ["fit", "--config", "{F}"],
    "object-keys": ["object-keys", "--data", "{F}"],
    "label": ["label", "--data", "{F}"],
    "render": ["render", "--data", "{F}", "--cameras", "agentview", "--image-size", "16"],
    "evaluate": ["evaluate", "--ckpt", "{F}", "--episodes", "1"],
    "experiment": ["experiment", "--config", "{F}", "--dry-run"],
    "analyze": ["analyze", "headline", "{F}", "--out", "{D}/h"],
    "relabel-rollouts": ["relabel-rollouts", "--ckpt", "{F}", "--episodes", "1", "--out", "{D}/r.hdf5"],
    "memory": ["memory", "stats", "--store", "{F}"],
    "reflector": ["reflector", "calibrate", "--instructor", "{D}", "--data", "{F}"],
    "zoo": ["zoo", "--manifest", "{F}", "list"],
    "upgrade": ["upgrade", "--base-ckpt", "{F}", "--data", "{F}", "--labels", "--out", "{D}/up"],
    "convert": ["convert", "--src", "{F}", "--dst", "{D}/out_lerobot"],
}
# commands that read no file a user hands them (why, for each)
NO_FILE: dict[str, str] = {
    "collect": "writes a new file from a task name; its arguments are checked in test_collect_args.py",
    "quickstart": "the main job: takes an output folder only and runs the whole pipeline",
    "validate": "Lightning's loop, the same --config parser as fit",
    "test": "Lightning's loop, the same --config parser as fit",
    "predict": "Lightning's loop, the same --config parser as fit",
}


def test_every_command_is_classified() -> None:
    names = set(COMMANDS) | set(LIGHTNING_COMMANDS)
    assert names == set(FILE_ARGS) | set(NO_FILE), sorted(names ^ (set(FILE_ARGS) | set(NO_FILE)))


@pytest.fixture(autouse=True)
def _root_logging_restored():
    """Commands run in-process here (`experiment` sets up the CLI's root log handler): leave the
    root logger as it was, so later tests' stderr holds only their own lines."""
    import logging

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("guides-pl")]


@pytest.mark.parametrize("command", sorted(FILE_ARGS))
@settings(max_examples=8, derandomize=True, database=None, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(st.binary(max_size=256), st.just(b""), st.just(b"\x89HDF\r\n\x1a\n" + b"\0" * 64),
                      st.just(b"model: {class_path: os.system}\n"), st.just(b"[1, 2")))
def test_a_crafted_file_fails_in_one_line(command: str, data: bytes, tmp_path_factory: pytest.TempPathFactory,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path_factory.mktemp(command.replace("-", "_"))
    crafted = root / "input.bin"
    crafted.write_bytes(data)
    out = root / "out"
    out.mkdir()
    argv = [a.replace("{F}", str(crafted)).replace("{D}", str(out)) for a in FILE_ARGS[command]]
    rc = cli_main(argv)
    _, err = capsys.readouterr()
    assert rc != 0, (argv, err[-800:])
    assert "Traceback" not in err, err[-2000:]
    lines = _error_lines(err)
    assert len(lines) == 1, (argv, err[-2000:])
    assert not list(Path(out).rglob("*")) or command in ("analyze",), sorted(Path(out).rglob("*"))
