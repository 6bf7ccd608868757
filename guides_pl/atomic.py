"""The atomic writer every layer uses: sibling temporary files, a synced rename, and the clean-up
of temp files a killed writer left. Bottom floor (stdlib only).

A writer creates `.<name>.<tag>-<host>-<pid>.tmp` next to its target and renames it over the
target when done, so a reader never sees a half-written file. Before the rename the temp file is
fsynced, and after it (on POSIX) the folder, so after a power loss the target is the old file or
the whole new one, never an empty or partial one. A SIGKILLed writer cannot delete its temp file;
the next writer of the same target removes the temp files whose writer is gone.
`atomic_output` (any library writes the temp path), `atomic_write_bytes` and `atomic_edit` are the
one way guides-pl writes a file that others read: results, reports, videos, manifests, indexes.
"Gone" is decided only for writers on this host (`os.kill(pid, 0)`): on a shared filesystem a
temp file of another host may belong to a live process, so it is left alone.
"""

from __future__ import annotations

import errno
import logging
import os
import re
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_edit", "atomic_output", "atomic_write_bytes", "remove_stale_temps", "replace_synced", "temp_path"]

log = logging.getLogger(__name__)


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname()) or "host"


def temp_path(target: str | Path, tag: str, suffix: str = "") -> Path:
    """The temp file this process writes `target` through: `.<name>.<tag>-<host>-<pid>.tmp<suffix>`
    (`suffix`, e.g. ".png", for writers that pick the format from the file name)."""
    target = Path(target)
    return target.with_name(f".{target.name}.{tag}-{_host()}-{os.getpid()}.tmp{suffix}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def remove_stale_temps(target: str | Path, tag: str) -> list[Path]:
    """Delete `target`'s temp files (of this `tag`) left by dead writers on this host.

    Returns the removed paths. The current process's own temp file is never touched.
    """
    target = Path(target)
    pattern = re.compile(rf"^\.{re.escape(target.name)}\.{re.escape(tag)}-(?P<host>.+)-(?P<pid>\d+)\.tmp(\.[A-Za-z0-9]+)?$")
    removed: list[Path] = []
    if not target.parent.is_dir():
        return removed
    host = _host()
    for p in target.parent.iterdir():
        m = pattern.match(p.name)
        if not m or m["host"] != host:
            continue
        pid = int(m["pid"])
        if pid == os.getpid() or _alive(pid):
            continue
        try:
            p.unlink()
        except FileNotFoundError:
            continue
        removed.append(p)
        log.warning("removed %s, left by writer pid %d that no longer runs", p, pid)
    return removed


def _fsync(path: Path, directory: bool = False) -> None:
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replace_synced(tmp: str | Path, target: str | Path) -> None:
    """`os.replace(tmp, target)` made durable: fsync `tmp` (its data, before the rename makes it
    the target), rename, then fsync the folder (the rename itself; POSIX only)."""
    tmp, target = Path(tmp), Path(target)
    _fsync(tmp, directory=tmp.is_dir())
    os.replace(tmp, target)
    if os.name == "posix":
        try:
            _fsync(target.parent, directory=True)
        except OSError as err:  # some filesystems (certain network mounts) cannot sync a folder
            if err.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
                raise


@contextmanager
def atomic_output(target: str | Path, tag: str = "write", suffix: str = "") -> Iterator[Path]:
    """Yield the temp path to write `target` through; synced and renamed over `target` when the
    block ends normally (:func:`replace_synced`), deleted when it raises. Temp files of dead
    writers of `target` are removed first.

        with atomic_output("results.png", suffix=".png") as tmp:
            fig.savefig(tmp)
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(target, tag)
    tmp = temp_path(target, tag, suffix)
    try:
        yield tmp
        replace_synced(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)  # gone after a successful replace; removes a partial write


@contextmanager
def atomic_edit(target: str | Path, tag: str = "edit") -> Iterator[Path]:
    """Yield a copy of the existing `target` to edit in place (an HDF5 opened "r+"); the copy is
    renamed over `target` when the block ends normally, deleted when it raises, so a reader never
    sees a half-edited file and an error leaves `target` as it was.

        with atomic_edit("demos.hdf5", "labels") as tmp, h5py.File(tmp, "r+") as f:
            f["data/demo_0"].attrs["x"] = 1
    """
    import shutil

    with atomic_output(target, tag) as tmp:
        shutil.copy2(target, tmp)
        yield tmp


def atomic_write_bytes(target: str | Path, data: bytes, tag: str = "write") -> Path:
    """Write `data` to `target` through a synced temp file and a rename; returns `target`."""
    with atomic_output(target, tag) as tmp:
        tmp.write_bytes(data)
    return Path(target)
