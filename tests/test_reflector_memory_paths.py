"""Issue 20 item 2: the execution log opens exactly the file it is given, whatever its name.

SQLite reads `file:` URIs: an unescaped '#' ends the path, '?' starts the options and '%XX' is
decoded, so `log#1.sqlite` used to open (or create) `log` — one probe wrote the log's tables into
an unrelated database there."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest

from guides_pl.reflector.embed import HashingEmbedder
from guides_pl.reflector.memory import ExecutionLog, ExecutionLogError

LIFT = "Lift the cube."
PAIR = ("The gripper is open above the cube.", "Move down toward the cube.")
# (name given to ExecutionLog, the file SQLite would open if the name were put in a URI unquoted)
NAMES = [("log#1.sqlite", "log"), ("log?mode=memory.sqlite", "log"), ("log%41.sqlite", "logA.sqlite"),
         ("a b%20c.sqlite", "a b c.sqlite"), ("x%3F.sqlite", "x?.sqlite")]


def _unrelated_db(path: Path) -> str:
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE invoices (id INTEGER PRIMARY KEY, total REAL)")
    conn.execute("INSERT INTO invoices (total) VALUES (12.5)")
    conn.commit()
    conn.close()
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("name, decoy", NAMES)
def test_a_log_named_with_uri_characters_opens_that_file_only(tmp_path: Path, name: str, decoy: str) -> None:
    decoy_sha = _unrelated_db(tmp_path / decoy)
    with ExecutionLog(tmp_path / name, embedder=HashingEmbedder()) as log:
        log.add(LIFT, *PAIR)
    assert hashlib.sha256((tmp_path / decoy).read_bytes()).hexdigest() == decoy_sha
    assert (tmp_path / name).is_file()
    with ExecutionLog(tmp_path / name, embedder=HashingEmbedder(), read_only=True) as log:
        assert [r.condition for r in log.records(LIFT)] == [PAIR[0]]


@pytest.mark.parametrize("name", ["db#1.sqlite", "db?x=1.sqlite", "db%23.sqlite"])
def test_an_existing_database_that_is_not_a_log_is_refused_and_left_untouched(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    sha = _unrelated_db(path)
    for read_only in (False, True):
        with pytest.raises(ExecutionLogError, match="not a guides-pl execution log") as info:
            ExecutionLog(path, embedder=HashingEmbedder(), read_only=read_only)
        assert str(path) in str(info.value)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == sha
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
