"""The model-zoo manifest: entries, their files and measured metrics, validated on load.

A manifest is a YAML (or JSON) file:

```yaml
schema_version: 1
entries:
  - name: lift-bct-base
    kind: base-policy            # base-policy | guidance | instructor | memory
    architecture: bc_transformer
    tasks: [Lift]
    epochs: 60
    card: cards/lift-bct-base.md   # relative to the manifest
    metrics:
      - {name: success_rate, value: 0.52, ci95: [0.38, 0.65], episodes: 50, seed: 1000,
         command: "guides-pl evaluate --ckpt zoo:lift-bct-base --episodes 50 --seed 1000"}
    files:
      - {name: model.ckpt, url: files/lift-bct-base.ckpt, size: 123456, sha256: "..."}
```
URLs may be `https://`/`http://`, `hf://repo_id/path/in/repo`, `file:///abs/path` or a path
relative to the manifest (models shipped in the repository).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import yaml

from guides_pl.shipped import shipped_dir

KINDS = ("base-policy", "guidance", "instructor", "memory")
SCHEMA_VERSION = 1
MANIFEST_ENV = "GUIDES_PL_MANIFEST"
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class ManifestError(ValueError):
    """A manifest that does not follow the schema; the message names the file and field."""


@dataclass(frozen=True)
class ZooFile:
    name: str  # plain file name inside the entry's cache folder
    url: str
    size: int
    sha256: str


@dataclass(frozen=True)
class ZooMetric:
    name: str
    value: float
    command: str
    episodes: int | None = None
    seed: int | None = None
    ci95: tuple[float, float] | None = None


@dataclass(frozen=True)
class ZooEntry:
    name: str
    kind: str
    architecture: str
    tasks: tuple[str, ...]
    files: tuple[ZooFile, ...]
    manifest_path: Path
    epochs: int | None = None
    metrics: tuple[ZooMetric, ...] = ()
    card: str | None = None
    description: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def base_dir(self) -> Path:
        """Folder relative URLs and the card are resolved against."""
        return self.manifest_path.parent

    def card_text(self) -> str | None:
        if not self.card:
            return None
        path = self.base_dir / self.card
        try:
            return path.read_text() if path.is_file() else None
        except (OSError, UnicodeDecodeError):
            return None


def _require(obj: dict, key: str, typ: type | tuple[type, ...], where: str) -> Any:
    if key not in obj:
        raise ManifestError(f"{where}: missing field {key!r}")
    value = obj[key]
    if not isinstance(value, typ) or (typ is int and isinstance(value, bool)):
        raise ManifestError(f"{where}: field {key!r} must be {getattr(typ, '__name__', typ)}, got {value!r}")
    return value


def _optional(obj: dict, key: str, typ: type | tuple[type, ...], where: str) -> Any:
    value = obj.get(key)
    if value is None:
        return None
    if not isinstance(value, typ) or (typ is int and isinstance(value, bool)):
        raise ManifestError(f"{where}: field {key!r} must be {getattr(typ, '__name__', typ)} or absent, got {value!r}")
    return value


def _parse_file(raw: Any, where: str) -> ZooFile:
    if not isinstance(raw, dict):
        raise ManifestError(f"{where}: must be a mapping, got {raw!r}")
    name = _require(raw, "name", str, where)
    pure = PurePosixPath(name)
    # A file name is confined to its entry's cache folder: no absolute paths, no '..'.
    if pure.is_absolute() or ".." in pure.parts or "\\" in name or len(pure.parts) != 1:
        raise ManifestError(f"{where}: field 'name' {name!r} points outside the cache folder")
    sha = _require(raw, "sha256", str, where).lower()
    if not _SHA256.match(sha):
        raise ManifestError(f"{where}: field 'sha256' is not 64 hex digits: {sha!r}")
    size = _require(raw, "size", int, where)
    if size < 0:
        raise ManifestError(f"{where}: field 'size' must be >= 0")
    url = _require(raw, "url", str, where)
    # a URL without a scheme is a file beside the manifest (models shipped in the repository):
    # it may not climb out of the manifest's folder, whatever its checksum says
    if "://" not in url:
        rel = PurePosixPath(url.replace("\\", "/"))
        if rel.is_absolute() or ".." in rel.parts:
            raise ManifestError(f"{where}: field 'url' {url!r} points outside the manifest's folder "
                                "(use a path below it, or a file:// / https:// / hf:// URL)")
    return ZooFile(name=name, url=url, size=size, sha256=sha)


def _parse_metric(raw: Any, where: str) -> ZooMetric:
    if not isinstance(raw, dict):
        raise ManifestError(f"{where}: must be a mapping, got {raw!r}")
    ci = raw.get("ci95")
    if ci is not None and (not isinstance(ci, list | tuple) or len(ci) != 2):
        raise ManifestError(f"{where}: field 'ci95' must be [low, high]")
    try:
        ci95 = (float(ci[0]), float(ci[1])) if ci is not None else None
    except (TypeError, ValueError) as err:
        raise ManifestError(f"{where}: field 'ci95' must hold two numbers, got {ci!r}") from err
    return ZooMetric(
        name=_require(raw, "name", str, where),
        value=float(_require(raw, "value", (int, float), where)),
        command=_require(raw, "command", str, where),
        episodes=_optional(raw, "episodes", int, where),
        seed=_optional(raw, "seed", int, where),
        ci95=ci95,
    )


def _parse_entry(raw: Any, where: str, manifest_path: Path) -> ZooEntry:
    if not isinstance(raw, dict):
        raise ManifestError(f"{where}: must be a mapping, got {raw!r}")
    name = _require(raw, "name", str, where)
    if not _NAME.match(name):
        raise ManifestError(f"{where}: field 'name' {name!r} may only use letters, digits, '.', '_' and '-'")
    where = f"{where} ({name})"
    kind = _require(raw, "kind", str, where)
    if kind not in KINDS:
        raise ManifestError(f"{where}: field 'kind' must be one of {KINDS}, got {kind!r}")
    files = _require(raw, "files", list, where)
    if not files:
        raise ManifestError(f"{where}: field 'files' is empty")
    tasks = _require(raw, "tasks", list, where)
    metrics = _optional(raw, "metrics", list, where) or []
    known = {"name", "kind", "architecture", "tasks", "files", "epochs", "metrics", "card", "description"}
    return ZooEntry(
        name=name,
        kind=kind,
        architecture=_require(raw, "architecture", str, where),
        tasks=tuple(str(t) for t in tasks),
        files=tuple(_parse_file(f, f"{where}.files[{i}]") for i, f in enumerate(files)),
        manifest_path=manifest_path,
        epochs=_optional(raw, "epochs", int, where),
        metrics=tuple(_parse_metric(m, f"{where}.metrics[{i}]") for i, m in enumerate(metrics)),
        card=_optional(raw, "card", str, where),
        description=str(raw.get("description") or ""),
        extra={k: v for k, v in raw.items() if k not in known},
    )


def load_manifest(path: str | Path) -> dict[str, ZooEntry]:
    """Parse and validate one manifest file; returns entries by name."""
    path = Path(path).resolve()
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ManifestError(f"{path}: cannot read manifest ({err.strerror})") from err
    except UnicodeDecodeError as err:  # a checkpoint or an archive given as the manifest
        raise ManifestError(f"{path}: not a YAML/JSON text file (byte {err.start} is not UTF-8)") from err
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, json.JSONDecodeError) as err:
        raise ManifestError(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'YAML'}: {err}") from err
    if not isinstance(data, dict):
        raise ManifestError(f"{path}: top level must be a mapping with 'schema_version' and 'entries'")
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ManifestError(f"{path}: field 'schema_version' must be {SCHEMA_VERSION}, got {version!r}")
    raw_entries = data.get("entries")
    if not isinstance(raw_entries, list):
        raise ManifestError(f"{path}: field 'entries' must be a list")
    entries: dict[str, ZooEntry] = {}
    for i, raw in enumerate(raw_entries):
        entry = _parse_entry(raw, f"{path}: entries[{i}]", path)
        if entry.name in entries:
            raise ManifestError(f"{path}: entries[{i}]: duplicate name {entry.name!r}")
        entries[entry.name] = entry
    return entries


def default_manifest_paths(extra: list[str | Path] | None = None) -> list[Path]:
    """The shipped manifest (package data of a wheel, or a checkout's `model_zoo/`), then
    `$GUIDES_PL_MANIFEST` (os.pathsep-separated), then `extra`. Later manifests override earlier
    entries of the same name."""
    paths: list[Path] = []
    zoo = shipped_dir("model_zoo")
    if zoo is not None and (zoo / "manifest.yaml").is_file():
        paths.append(zoo / "manifest.yaml")
    for p in os.environ.get(MANIFEST_ENV, "").split(os.pathsep):
        if p:
            paths.append(Path(p))
    paths.extend(Path(p) for p in extra or [])
    return paths


def load_zoo(manifests: list[str | Path] | None = None) -> dict[str, ZooEntry]:
    """All entries of the default manifests plus `manifests`."""
    entries: dict[str, ZooEntry] = {}
    for path in default_manifest_paths(manifests):
        entries.update(load_manifest(path))
    return entries
