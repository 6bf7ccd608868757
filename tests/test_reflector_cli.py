"""`guides-pl memory stats|export|import|prune` and Reflector config loading."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guides_pl.cli import main as cli
from guides_pl.reflector.embed import HashingEmbedder
from guides_pl.reflector.loop import ReflectorConfig
from guides_pl.reflector.memory import ExecutionLog

ROOT = Path(__file__).resolve().parents[1]
TASK = "Lift the cube."


def _store(path: Path) -> Path:
    with ExecutionLog(path, embedder=HashingEmbedder()) as log:
        log.add_episode(TASK, [("gripper far above cube", "move down"), ("gripper around cube", "close gripper")],
                        True, {"run_id": "r1", "episode": 0})
        log.add("Open the door.", "gripper at handle", "turn the handle", source="reflector")
    return path


def test_memory_cli_roundtrip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = _store(tmp_path / "m.sqlite")
    assert cli(["memory", "stats", "--store", str(store), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["records"] == 3 and st["tasks"] == {TASK: 2, "Open the door.": 1} and st["sources"]["reflector"] == 1
    assert cli(["memory", "stats", "--store", str(store)]) == 0
    assert "records         3" in capsys.readouterr().out

    out = tmp_path / "lift.jsonl"
    assert cli(["memory", "export", "--store", str(store), "--out", str(out), "--task", TASK]) == 0
    assert len(out.read_text().splitlines()) == 2
    other = tmp_path / "other.sqlite"
    args = ["memory", "import", "--store", str(other), "--embedder", "hashing", "--in", str(out)]
    assert cli(args) == 0 and "2 added" in capsys.readouterr().out
    assert cli(args) == 0 and "0 added, 2 merged" in capsys.readouterr().out

    assert cli(["memory", "prune", "--store", str(store), "--embedder", "hashing"]) == 2
    assert cli(["memory", "prune", "--store", str(store), "--embedder", "hashing", "--max-records", "1", "--dry-run"]) == 0
    assert "would delete 2" in capsys.readouterr().out
    assert cli(["memory", "prune", "--store", str(store), "--embedder", "hashing", "--source", "reflector", "--all"]) == 0
    assert "deleted 1 records; store has 2" in capsys.readouterr().out


def test_memory_cli_errors_name_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "broken.sqlite"
    bad.write_bytes(b"\x00garbage" * 100)
    assert cli(["memory", "stats", "--store", str(bad)]) == 2
    assert "broken.sqlite" in capsys.readouterr().err
    assert cli(["memory", "stats", "--store", str(tmp_path / "missing.sqlite")]) == 2
    assert "missing.sqlite" in capsys.readouterr().err and not (tmp_path / "missing.sqlite").exists()
    store = _store(tmp_path / "m.sqlite")
    assert cli(["memory", "import", "--store", str(store), "--embedder", "hashing", "--in", str(tmp_path / "no.jsonl")]) == 2
    assert "no.jsonl" in capsys.readouterr().err


def test_reflector_config_load(tmp_path: Path) -> None:
    cfg = ReflectorConfig.load(ROOT / "configs/reflector/template.yaml")
    assert cfg.llm == "template" and cfg.tau == 0.7 and cfg.store.endswith(".sqlite")
    assert ReflectorConfig.load(ROOT / "configs/reflector/openai_endpoint.yaml").llm_base_url.startswith("http://127.0.0.1")
    assert ReflectorConfig.load("runs/mem.sqlite").store == "runs/mem.sqlite"
    bad = tmp_path / "bad.yaml"
    bad.write_text("store: x.sqlite\ntua: 0.5\n")
    with pytest.raises(ValueError, match=r"bad.yaml: unknown Reflector field\(s\) \['tua'\]"):
        ReflectorConfig.load(bad)
    bad.write_text("tau: 0.5\n")
    with pytest.raises(ValueError, match="bad.yaml: field 'store'"):
        ReflectorConfig.load(bad)
