"""Sibling temporary files for atomic writes, and the clean-up of ones a killed writer left.

A writer creates `.<name>.<tag>-<host>-<pid>.tmp` next to its target and renames it over the
target when done, so a reader never sees a half-written file. A SIGKILLed writer cannot delete
its temp file; the next writer of the same target removes the temp files whose writer is gone.
"Gone" is decided only for writers on this host (`os.kill(pid, 0)`): on a shared filesystem a
temp file of another host may belong to a live process, so it is left alone.
"""

from __future__ import annotations

import logging
import os
import re
import socket
from pathlib import Path

log = logging.getLogger(__name__)


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname()) or "host"


def temp_path(target: str | Path, tag: str) -> Path:
    """The temp file this process writes `target` through: `.<name>.<tag>-<host>-<pid>.tmp`."""
    target = Path(target)
    return target.with_name(f".{target.name}.{tag}-{_host()}-{os.getpid()}.tmp")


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
    pattern = re.compile(rf"^\.{re.escape(target.name)}\.{re.escape(tag)}-(?P<host>.+)-(?P<pid>\d+)\.tmp$")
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
