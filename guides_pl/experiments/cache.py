"""What a cached experiment stage was made from: a digest of its inputs stored beside its output.

`guides-pl experiment` reuses an arm's `final.ckpt` and `rollouts.json` across runs (hours of
rollouts on a CPU). Reuse by file existence alone kept a finished arm after its options changed
(an arm's `rollout: {oracle: ...}` edited, a retrained checkpoint): the table then mixed results of
two configurations under one name. Each stage now records `inputs_digest` (sha256 of its resolved
options and of the checkpoint file it starts from) and is run again when the digest differs; the
old output is kept beside it as `<name>.stale-<digest>.<ext>`, never overwritten.

What the digest covers: the fine-tune arguments, training seed, data spec and base checkpoint
content (training); the policy entry, the checkpoint content, the rollout-policy options and the
rollout settings that decide outcomes (rollouts), and the content of every data file and
Instructor the stage reads (`content_digests`): relabelling a file or retraining an Instructor in
place reruns what read it. Outputs written before digests were recorded are reused, with a log line.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import logging
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: rollout settings that change how episodes are run, not what happens in them
OUTCOME_FREE_ROLLOUT_KEYS = frozenset({
    "n_workers", "episode_timeout_s", "startup_timeout_s", "max_attempts", "mujoco_gl", "backend", "address",
    "video_episodes", "video_dir", "video_camera", "video_size", "video_fps",
})
DIGEST_KEY = "inputs_digest"


def file_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 of a file's bytes ('missing:<path>' when there is no such file). Hashed once per
    (path, size, mtime): every arm and seed of a run digests the same base checkpoint."""
    p = Path(path)
    if not p.is_file():
        return f"missing:{p}"
    st = p.stat()
    return _sha256(str(p.resolve()), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=256)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    from guides_pl.zoo.download import sha256_of  # the zoo's verifier: one file hasher in the project

    return sha256_of(Path(path))


def folder_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 over a folder's files (relative names and contents; each file hashed once per version)."""
    root = Path(path)
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(f"{f.relative_to(root)}\0{file_sha256(f)}\0".encode())
    return h.hexdigest()


def content_digests(data_paths: Any = None, instructor: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """{"data": {path: sha256}, "instructor": sha256 | None}: what a stage read, by content.

    data_paths: a path or a list of them (a data spec's `paths`, a source's `dataset`).
    instructor: Instructor options (`checkpoint`: a folder, an archive or zoo:NAME)."""
    from guides_pl.zoo.resolve import resolve_path

    paths = [data_paths] if isinstance(data_paths, str | os.PathLike) else list(data_paths or [])
    out: dict[str, Any] = {"data": {str(p): file_sha256(p) for p in paths}, "instructor": None}
    ref = (instructor or {}).get("checkpoint")
    if ref:
        path = Path(resolve_path(str(ref)))
        out["instructor"] = folder_sha256(path) if path.is_dir() else file_sha256(path)
    return out


def inputs_digest(inputs: Mapping[str, Any]) -> str:
    """sha256 of `inputs` as canonical JSON (sorted keys; paths and other objects as strings)."""
    return hashlib.sha256(json.dumps(inputs, sort_keys=True, default=str).encode()).hexdigest()


def rollout_settings(rollout: Mapping[str, Any]) -> dict[str, Any]:
    """The rollout settings that decide outcomes (episodes, horizon, seeds, ...)."""
    return {k: v for k, v in rollout.items() if k not in OUTCOME_FREE_ROLLOUT_KEYS}


def recorded_digest(record: Path) -> str | None:
    """The `inputs_digest` a stage's JSON record holds (None: no record, or one written before)."""
    if not record.is_file():
        return None
    try:
        return json.loads(record.read_text()).get(DIGEST_KEY)
    except (OSError, ValueError, AttributeError):
        return None


def reusable(outputs: list[Path], record: Path, digest: str) -> bool:
    """Whether a stage's cached `outputs` (its record among them or beside them) were made from
    the same inputs. On a mismatch the outputs are moved aside (`<stem>.stale-<old digest>`) and
    False is returned: the caller runs the stage again. Missing outputs: False."""
    if not all(p.is_file() for p in outputs):
        return False
    old = recorded_digest(record)
    if old is None:
        log.info("%s: written before inputs were recorded; reused as it is", record if record.is_file() else outputs[0])
        return True
    if old == digest:
        return True
    for p in dict.fromkeys([*outputs, record]):
        if p.is_file():
            p.replace(p.with_name(f"{p.stem}.stale-{old[:12]}{p.suffix}"))
    log.warning("%s: made from other inputs (digest %s, now %s); kept as *.stale-%s and run again",
                outputs[0], old[:12], digest[:12], old[:12])
    return False


@contextlib.contextmanager
def stage_lock(path: Path, what: str) -> Iterator[None]:
    """An exclusive lock (`fcntl.flock` on `path`, created with its folder) held while a stage
    checks its cache, runs and writes: two `experiment` runs into one folder trained every arm
    twice; now the second waits here and then finds the first one's outputs (`reusable`). The
    kernel drops the lock when its holder dies (kill -9 included), so no stale lock is left."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+b") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.info("%s: another run holds %s; waiting for it", what, path)
            fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
