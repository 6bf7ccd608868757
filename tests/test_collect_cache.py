"""`guides-pl collect` never recollects what exists: the content-hash cache of collections."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from guides_pl.envs.collect_cache import (
    _CODE,
    ATTR_COLLECT_KEY,
    code_version,
    collect_args,
    collect_key,
    stored_key,
)


def _demos(path: Path) -> dict[str, np.ndarray]:
    out = {}
    with h5py.File(path, "r") as f:
        f["data"].visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None)
    return out


def test_key_covers_content_arguments_and_the_expert_code() -> None:
    base = collect_args("Lift", 10, seed=0)
    assert collect_key(base) == collect_key(collect_args("Lift", 10, seed=0))
    for other in (collect_args("Lift", 10, seed=1), collect_args("Lift", 11), collect_args("Door", 10),
                  collect_args("Lift", 10, cameras=("agentview",)), collect_args("Lift", 10, image_size=32),
                  collect_args("Lift", 10, horizon=50), collect_args("Lift", 10, variety=0.0)):
        assert collect_key(other) != collect_key(base)
    experts = Path(__file__).resolve().parents[1] / "guides_pl" / "envs" / "experts"
    assert {p.name for p in experts.glob("*.py")} <= {p.name for p in _CODE}
    assert len(code_version()) == 64


@pytest.mark.slow
def test_cli_reuses_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from guides_pl.envs.collect_cli import main
    from guides_pl.instructor.label_cli import main as label_main

    monkeypatch.setenv("GUIDES_PL_CACHE", str(tmp_path / "cache"))
    argv = ["--task", "Lift", "--episodes", "1", "--seed", "3", "--no-progress"]
    first = tmp_path / "a" / "lift.hdf5"
    assert main([*argv, "--out", str(first)]) == 0
    assert "wrote 1 Lift demos" in capsys.readouterr().out
    [entry] = (tmp_path / "cache" / "collect").glob("Lift_1ep_seed3_*.hdf5")
    key = stored_key(entry, 1)
    assert key is not None and stored_key(first, 1) == key

    second = tmp_path / "b" / "lift.hdf5"
    assert main([*argv, "--out", str(second)]) == 0
    assert "reused the cached collection of 1 Lift demos" in capsys.readouterr().out
    a, b = _demos(first), _demos(second)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert main([*argv, "--out", str(second)]) == 0
    assert "already holds these 1 Lift demos" in capsys.readouterr().out

    # labels written into the output in place do not reach the cache (a copy, not a link)
    assert label_main(["--data", str(second)]) == 0
    with h5py.File(entry, "r") as f:
        assert "instructions" not in f["data/demo_0"]
    # a damaged entry is not reused: collected again, the same demos
    entry.write_bytes(entry.read_bytes()[:1000])
    third = tmp_path / "c" / "lift.hdf5"
    assert main([*argv, "--out", str(third)]) == 0
    assert "wrote 1 Lift demos" in capsys.readouterr().out
    c = _demos(third)
    assert all(np.array_equal(a[k], c[k]) for k in a)
    assert stored_key(entry, 1) == key

    # another file at the entry's name (another key) is not this collection
    with h5py.File(entry, "a") as f:
        f["data"].attrs[ATTR_COLLECT_KEY] = "0" * 64
    assert main([*argv, "--out", str(tmp_path / "d" / "lift.hdf5")]) == 0
    assert "wrote 1 Lift demos" in capsys.readouterr().out
    assert main([*argv, "--out", str(tmp_path / "e" / "lift.hdf5"), "--no-cache"]) == 0
    assert "wrote 1 Lift demos" in capsys.readouterr().out
