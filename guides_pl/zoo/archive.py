"""Archive extraction confined to its target folder (zoo files may be .tar.gz / .zip bundles)."""

from __future__ import annotations

import tarfile
import zipfile
from pathlib import Path


class UnsafeArchiveError(ValueError):
    """An archive member that would escape the target folder (absolute path, '..', link)."""


def _check_member(archive: Path, name: str, target: Path) -> None:
    dest = (target / name).resolve()
    if Path(name).is_absolute() or ".." in Path(name).parts or (dest != target and target not in dest.parents):
        raise UnsafeArchiveError(f"{archive}: member {name!r} would be extracted outside {target}")


def safe_extract(archive: str | Path, target: str | Path) -> list[Path]:
    """Extract a .tar(.gz|.bz2|.xz) or .zip into `target`, refusing members outside it and links.

    Every member is checked before anything is written, so a bad archive writes nothing."""
    archive, target = Path(archive), Path(target).resolve()
    target.mkdir(parents=True, exist_ok=True)
    if zipfile.is_zipfile(archive):
        with zipfile.ZipFile(archive) as zf:
            names = zf.namelist()
            for name in names:
                _check_member(archive, name, target)
            zf.extractall(target)
        return [target / n for n in names]
    with tarfile.open(archive) as tf:
        members = tf.getmembers()
        for m in members:
            _check_member(archive, m.name, target)
            if m.issym() or m.islnk() or m.isdev():
                raise UnsafeArchiveError(f"{archive}: member {m.name!r} is a link or device; refused")
        tf.extractall(target, members=members, filter="data")
    return [target / m.name for m in members]
