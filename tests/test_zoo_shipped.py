"""The models shipped in model_zoo/: files match their manifest, load, and reproduce their card."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guides_pl.zoo.download import fetch
from guides_pl.zoo.manifest import load_manifest

MANIFEST = Path(__file__).resolve().parents[1] / "model_zoo" / "manifest.yaml"
ENTRIES = load_manifest(MANIFEST)


def test_the_default_zoo_is_the_shipped_manifest(monkeypatch):
    """`zoo list` with no options reads the manifest guides_pl.shipped finds (package data in a
    wheel, model_zoo/ in a checkout); tests/test_wheel.py checks the wheel's side."""
    from guides_pl.zoo.manifest import MANIFEST_ENV, default_manifest_paths, load_zoo

    monkeypatch.delenv(MANIFEST_ENV, raising=False)
    assert default_manifest_paths() == [MANIFEST]
    assert sorted(load_zoo()) == sorted(ENTRIES)


@pytest.mark.parametrize("name", sorted(ENTRIES))
def test_shipped_entry_downloads_verified_and_has_a_card(name, tmp_path):
    entry = ENTRIES[name]
    path = fetch(name, [MANIFEST], root=tmp_path, progress=False)  # copies + sha256 check
    assert path.stat().st_size == entry.files[0].size
    assert entry.card_text(), f"{name}: model card {entry.card} missing"


@pytest.mark.parametrize("name", [n for n, e in ENTRIES.items() if e.kind in ("base-policy", "guidance")])
def test_shipped_policies_load_without_their_training_files(name, tmp_path):
    from guides_pl.evaluation.specs import read_checkpoint_metadata

    path = fetch(name, [MANIFEST], root=tmp_path, progress=False)
    meta = read_checkpoint_metadata(str(path))
    # the env the checkpoint builds is the task its entry is listed under
    assert meta["kind"] == ENTRIES[name].kind and meta.get("env_args", {}).get("env_name") in ENTRIES[name].tasks


@pytest.mark.slow
def test_evaluate_reproduces_the_base_card(tmp_path, monkeypatch, capsys):
    """`guides-pl evaluate --ckpt zoo:lift-bct-base` on the card's seeds lands in its interval."""
    from guides_pl.evaluation.evaluate_cli import main

    monkeypatch.setenv("GUIDES_PL_CACHE", str(tmp_path / "cache"))
    m = ENTRIES["lift-bct-base"].metrics[0]
    out = tmp_path / "eval"
    argv = ["--ckpt", "zoo:lift-bct-base", "--episodes", str(m.episodes), "--workers", "1", "--horizon", "200",
            "--seed", str(m.seed), "--out", str(out), "--quiet"]
    assert main(argv) == 0
    rate = json.loads((out / "result.json").read_text())["runs"][0]["summary"]["success_rate"]
    assert m.ci95[0] <= rate <= m.ci95[1]
