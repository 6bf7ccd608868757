"""Add a model to a manifest: copy its file next to the manifest, record size and sha256.

    python -m guides_pl.zoo.publish --manifest model_zoo/manifest.yaml --name lift-bct-base \\
        --kind base-policy --architecture bc_transformer --tasks Lift --epochs 20 \\
        --file runs/.../last.ckpt --metrics-json result.json --command "guides-pl evaluate ..."

A folder (e.g. a saved Instructor) is packed as a .tar.gz first. The manifest is rewritten
atomically and validated before it replaces the old one.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tarfile
from pathlib import Path

import yaml

from guides_pl.atomic import atomic_output
from guides_pl.zoo.download import sha256_of
from guides_pl.zoo.manifest import KINDS, load_manifest


def _pack(folder: Path, dest: Path) -> Path:
    with atomic_output(dest) as tmp, tarfile.open(tmp, "w:gz") as tf:
        for p in sorted(folder.rglob("*")):
            if p.is_file() and "lightning_logs" not in p.parts:
                tf.add(p, arcname=str(p.relative_to(folder)))
    return dest


def add_entry(manifest: Path, name: str, kind: str, architecture: str, tasks: list[str], source: Path,
              epochs: int | None = None, metrics: list[dict] | None = None, description: str = "",
              card: str | None = None) -> dict:
    """Copy `source` to `<manifest dir>/files/`, then add or replace entry `name` in `manifest`."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    files_dir = manifest.parent / "files"
    files_dir.mkdir(parents=True, exist_ok=True)
    if source.is_dir():
        stored = _pack(source, files_dir / f"{name}.tar.gz")
    else:
        stored = files_dir / f"{name}{''.join(source.suffixes) or '.bin'}"
        shutil.copyfile(source, stored)
    entry = {
        "name": name, "kind": kind, "architecture": architecture, "tasks": tasks, "epochs": epochs,
        "description": description, "card": card, "metrics": metrics or [],
        "files": [{"name": stored.name, "url": f"files/{stored.name}", "size": stored.stat().st_size,
                   "sha256": sha256_of(stored)}],
    }
    doc = yaml.safe_load(manifest.read_text()) if manifest.is_file() else None
    doc = doc or {"schema_version": 1, "entries": []}
    doc["entries"] = [e for e in doc.get("entries") or [] if e.get("name") != name] + [entry]
    with atomic_output(manifest, suffix=".yaml") as tmp:
        tmp.write_text("# guides-pl model zoo. Schema: model_zoo/README.md; validated by guides_pl.zoo.manifest.\n"
                       + yaml.safe_dump(doc, sort_keys=False))
        load_manifest(tmp)  # never replace a valid manifest by an invalid one
    return entry


def _metrics_from_rollouts(path: Path, command: str) -> list[dict]:
    """success_rate (+ Wilson 95% interval) from an `evaluate` result.json or a rollouts.json."""
    data = json.loads(path.read_text())
    run = data["runs"][0] if "runs" in data else data
    s = run["summary"]
    ci = s.get("success_ci95")
    if not ci and "successes" in s:  # a rollouts.json carries the counts, not the interval
        from guides_pl.stats import wilson_interval

        ci = wilson_interval(int(s["successes"]), int(s["episodes"]))
    metric = {"name": "success_rate", "value": float(s["success_rate"]), "episodes": int(s["episodes"]),
              "seed": int(run["seed"]), "command": command}
    if ci:
        metric["ci95"] = [float(ci[0]), float(ci[1])]
    return [metric]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m guides_pl.zoo.publish", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--manifest", type=Path, required=True)
    p.add_argument("--name", required=True)
    p.add_argument("--kind", required=True, choices=KINDS)
    p.add_argument("--architecture", required=True)
    p.add_argument("--tasks", nargs="+", required=True)
    p.add_argument("--file", type=Path, required=True, help="checkpoint file or folder (packed as .tar.gz)")
    p.add_argument("--epochs", type=int)
    p.add_argument("--metrics-json", type=Path, help="evaluate's result.json (or a rollouts.json)")
    p.add_argument("--command", default="", help="the command that measured the metrics")
    p.add_argument("--description", default="")
    p.add_argument("--card", help="model card path relative to the manifest")
    args = p.parse_args(argv)
    metrics = _metrics_from_rollouts(args.metrics_json, args.command) if args.metrics_json else []
    entry = add_entry(args.manifest, args.name, args.kind, args.architecture, args.tasks, args.file,
                      args.epochs, metrics, args.description, args.card)
    print(f"{args.manifest}: {entry['name']} -> {entry['files'][0]['name']} ({entry['files'][0]['size']} bytes)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
