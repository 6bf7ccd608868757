"""The one archive extractor of guides-pl (zoo bundles, saved Instructors as .tar.gz / .zip).

`safe_extract` checks every member before anything is written and names each refused one
(absolute paths — zip members included, which `zipfile` would silently re-root —, `..`, links,
devices); it extracts into a hidden temporary folder beside the target and renames it into place,
so the target is either the whole archive or untouched, and a failure leaves nothing behind.
"""

from __future__ import annotations

import os
import shutil
import stat
import tarfile
import zipfile
from pathlib import Path, PurePosixPath, PureWindowsPath


class ArchiveError(ValueError):
    """An archive that cannot be extracted (not a zip/tar, truncated); names the file."""


class UnsafeArchiveError(ArchiveError):
    """Archive members that would escape the target folder (absolute path, '..', link, device)."""


def _escapes(name: str) -> str | None:
    """Why member `name` would land outside the target, or None."""
    posix, win = PurePosixPath(name), PureWindowsPath(name)
    if posix.is_absolute() or win.is_absolute() or win.drive or name.startswith(("/", "\\")):
        return "absolute path"
    if ".." in posix.parts or ".." in win.parts:
        return "'..' in its path"
    return None


def _zip_refusals(zf: zipfile.ZipFile) -> list[str]:
    out = []
    for info in zf.infolist():
        why = _escapes(info.filename)
        mode = info.external_attr >> 16
        if why is None and (stat.S_ISLNK(mode) or stat.S_ISCHR(mode) or stat.S_ISBLK(mode) or stat.S_ISFIFO(mode)):
            why = "a link or device"
        if why:
            out.append(f"{info.filename!r} ({why})")
    return out


def _tar_refusals(tf: tarfile.TarFile) -> list[str]:
    out = []
    for m in tf.getmembers():
        why = _escapes(m.name)
        if why is None and (m.issym() or m.islnk() or m.isdev() or m.isfifo()):
            why = "a link or device"
        if why:
            out.append(f"{m.name!r} ({why})")
    return out


def _open(archive: Path) -> zipfile.ZipFile | tarfile.TarFile:
    try:
        return zipfile.ZipFile(archive) if zipfile.is_zipfile(archive) else tarfile.open(archive)
    except (zipfile.BadZipFile, tarfile.TarError, EOFError, OSError) as err:
        raise ArchiveError(f"{archive}: not a readable zip or tar archive ({err})") from err


def safe_extract(archive: str | Path, target: str | Path) -> list[Path]:
    """Extract a .tar(.gz|.bz2|.xz) or .zip into `target` (replacing it), all or nothing.

    Returns:
        the paths of the extracted members, under `target`.

    Raises:
        UnsafeArchiveError: naming the archive and every refused member; nothing is written.
        ArchiveError: the archive cannot be read; `target` is left as it was.
    """
    archive, target = Path(archive), Path(target).resolve()
    if not archive.is_file():
        raise ArchiveError(f"{archive}: no such archive file")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.extract-{os.getpid()}.tmp")
    old = target.with_name(f".{target.name}.old-{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with _open(archive) as ar:
            is_zip = isinstance(ar, zipfile.ZipFile)
            refused = _zip_refusals(ar) if is_zip else _tar_refusals(ar)
            if refused:
                raise UnsafeArchiveError(f"{archive}: refused member(s) {', '.join(refused)}; nothing was extracted")
            names = ar.namelist() if is_zip else ar.getnames()
            tmp.mkdir()
            try:
                if is_zip:
                    ar.extractall(tmp)
                else:
                    ar.extractall(tmp, filter="data")  # a second line of defence
            except (zipfile.BadZipFile, tarfile.TarError, EOFError, OSError) as err:
                raise ArchiveError(f"{archive}: extraction failed, truncated or corrupt archive ({err})") from err
        if target.exists():
            target.rename(old)
        tmp.rename(target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return [target / n for n in names]
