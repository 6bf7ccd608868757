"""`python -m guides_pl.zoo.publish`: a rollouts.json (counts, no interval) becomes a card metric
with its Wilson interval, and the new entry downloads and verifies like a shipped one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guides_pl.stats import wilson_interval
from guides_pl.zoo.manifest import load_manifest
from guides_pl.zoo.publish import main as publish


def test_publish_from_a_rollouts_json_records_the_interval(tmp_path: Path) -> None:
    ckpt = tmp_path / "final.ckpt"
    ckpt.write_bytes(b"weights" * 100)
    rollouts = tmp_path / "rollouts.json"
    rollouts.write_text(json.dumps({"seed": 7000, "summary": {"episodes": 50, "successes": 31, "success_rate": 0.62}}))
    manifest = tmp_path / "zoo" / "manifest.yaml"
    rc = publish(["--manifest", str(manifest), "--name", "lift-x", "--kind", "guidance", "--architecture",
                  "bc_transformer", "--tasks", "Lift", "--file", str(ckpt), "--metrics-json", str(rollouts),
                  "--command", "guides-pl evaluate --ckpt zoo:lift-x --episodes 50 --seed 7000"])
    assert rc == 0
    entry = load_manifest(manifest)["lift-x"]
    metric = entry.metrics[0]
    assert (metric.value, metric.episodes, metric.seed) == (0.62, 50, 7000)
    assert metric.ci95 == pytest.approx(wilson_interval(31, 50))
    stored = manifest.parent / "files" / "lift-x.ckpt"
    assert stored.read_bytes() == ckpt.read_bytes() and entry.files[0].size == stored.stat().st_size
