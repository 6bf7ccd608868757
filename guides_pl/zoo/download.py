"""Checksummed, resumable downloads of zoo files into the cache.

Finished files live at `<cache>/<entry>/<file>` and are only ever put there by an atomic rename
after their sha256 matched; `hf://` files stay in huggingface_hub's own cache and are verified there. Interrupted downloads wait in `<cache>/.incomplete/<sha256>.part`
and resume with an HTTP range request; a file whose checksum does not match is deleted and
refused.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import unquote, urlparse

from guides_pl.zoo.manifest import ZooEntry, ZooFile, load_zoo

CACHE_ENV = "GUIDES_PL_CACHE"
_CHUNK = 1 << 20

log = logging.getLogger(__name__)


class ZooError(RuntimeError):
    """A download or verification that failed; the message names the entry, file and cause."""


def cache_dir() -> Path:
    """`$GUIDES_PL_CACHE`, else the platform's user cache folder (e.g. ~/.cache/guides-pl)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("guides-pl"))


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


def cached_path(entry: ZooEntry, zfile: ZooFile, root: Path | None = None) -> Path:
    """Where a verified file lives; refuses anything that would land outside the cache."""
    root = (root or cache_dir()).resolve()
    path = (root / entry.name / zfile.name).resolve()
    if root not in path.parents:
        raise ZooError(f"zoo entry {entry.name!r}: file {zfile.name!r} would be written outside the cache {root}")
    return path


def _progress(total: int, initial: int, desc: str, enabled: bool):
    from guides_pl.progress import ProgressBar

    return ProgressBar(desc, total, initial=initial, bytes_=True, enabled=enabled, transient=True)


def _http_download(url: str, part: Path, zfile: ZooFile, timeout: float, progress: bool) -> bool:
    """Fetch `url` into `part`, resuming it; never writes past the manifest's size. Returns True when
    the server had more to send than the declared size (the excess was not written)."""
    import requests

    have = part.stat().st_size if part.exists() else 0
    if have > zfile.size:  # longer than the real file: cannot be a prefix of it
        part.unlink()
        have = 0
    if have == zfile.size:
        part.touch()  # an empty file's part is complete before it exists
        return False
    headers = {"Range": f"bytes={have}-"} if have else {}
    overran = False
    try:
        with requests.get(url, headers=headers, stream=True, timeout=timeout) as resp:
            if resp.status_code == 404:
                raise ZooError(f"{url}: not found (HTTP 404)")
            if resp.status_code not in (200, 206):
                raise ZooError(f"{url}: HTTP {resp.status_code}")
            if have and resp.status_code == 200:  # server ignored the range: start over
                have = 0
            mode = "ab" if have else "wb"
            left = zfile.size - have
            with open(part, mode) as f, _progress(zfile.size, have, zfile.name, progress) as bar:
                for chunk in resp.iter_content(_CHUNK):
                    if len(chunk) > left:  # the manifest's size is the cap: stop reading there
                        overran = True
                        chunk = chunk[:left]
                    f.write(chunk)
                    left -= len(chunk)
                    bar.advance(len(chunk))
                    if overran:
                        break
    except requests.Timeout as err:
        raise ZooError(f"{url}: timed out after {timeout:g} s (partial download kept for resume)") from err
    except (requests.ConnectionError, requests.exceptions.ChunkedEncodingError) as err:
        raise ZooError(f"{url}: connection failed or was cut ({err.__class__.__name__}); partial download kept") from err
    got = part.stat().st_size
    if got != zfile.size:
        raise ZooError(f"{url}: got {got} of {zfile.size} bytes (truncated; rerun to resume)")
    return overran


def _copy_capped(src: Path, part: Path, size: int) -> bool:
    """Copy at most `size` bytes of `src` into `part`; True when `src` is longer than that."""
    with open(src, "rb") as fin, open(part, "wb") as fout:
        left = size
        while left > 0:
            chunk = fin.read(min(_CHUNK, left))
            if not chunk:
                break
            fout.write(chunk)
            left -= len(chunk)
        return bool(fin.read(1))


def _local_source(url: str, entry: ZooEntry) -> Path:
    if url.startswith("file://"):
        return Path(unquote(urlparse(url).path))
    return (entry.base_dir / url).resolve()


def _hf_repo_file(url: str) -> tuple[str, str]:
    bits = url[len("hf://"):].split("/")
    if len(bits) < 3 or not all(bits):
        raise ZooError(f"{url}: hf:// URLs are hf://<owner>/<repo>/<path in repo>")
    return "/".join(bits[:2]), "/".join(bits[2:])


def _hf_cached(entry: ZooEntry, zfile: ZooFile) -> Path:
    """An `hf://` file in huggingface_hub's own cache (downloaded there when missing; not copied
    into ours), checked against the manifest's size and sha256."""
    from huggingface_hub import hf_hub_download

    repo_id, filename = _hf_repo_file(zfile.url)
    path = Path(hf_hub_download(repo_id=repo_id, filename=filename))
    where = f"zoo entry {entry.name!r}: file {zfile.name!r} from {zfile.url}"
    if path.stat().st_size != zfile.size:
        raise ZooError(f"{where}: {path.stat().st_size} bytes in huggingface_hub's cache ({path}), not the "
                       f"manifest's {zfile.size}; refused")
    digest = sha256_of(path)
    if digest != zfile.sha256:
        raise ZooError(f"{where}: sha256 {digest} in huggingface_hub's cache ({path}) does not match the "
                       f"manifest's {zfile.sha256}; refused")
    return path


def download_file(entry: ZooEntry, zfile: ZooFile, root: Path | None = None, timeout: float = 30.0,
                  progress: bool = True) -> Path:
    """Fetch one file into the cache (or find it there), verify its sha256, return its path.
    `hf://` files stay in huggingface_hub's cache (`HF_HOME`), verified there."""
    if urlparse(zfile.url).scheme == "hf":
        return _hf_cached(entry, zfile)
    dest = cached_path(entry, zfile, root)
    if dest.is_file() and dest.stat().st_size == zfile.size and sha256_of(dest) == zfile.sha256:
        return dest
    incomplete = dest.parents[1] / ".incomplete"
    incomplete.mkdir(parents=True, exist_ok=True)
    part = incomplete / f"{zfile.sha256}.part"
    url = zfile.url
    scheme = urlparse(url).scheme
    if scheme in ("http", "https"):
        overran = _http_download(url, part, zfile, timeout, progress)
    else:
        src = _local_source(url, entry)
        if not src.is_file():
            raise ZooError(f"zoo entry {entry.name!r}: file {zfile.name!r}: {src} does not exist")
        overran = _copy_capped(src, part, zfile.size)
    where = f"zoo entry {entry.name!r}: file {zfile.name!r} from {url}"
    digest = sha256_of(part)
    if digest != zfile.sha256:
        part.unlink()
        cut = f" (cut at the manifest's size of {zfile.size} bytes: the source sent more)" if overran else ""
        raise ZooError(
            f"{where}: sha256 {digest}{cut} does not match the manifest's {zfile.sha256}; refused and deleted"
        )
    if overran:
        log.warning("%s: the source holds more than the manifest's size of %d bytes; stopped there, the "
                    "excess was not written", where, zfile.size)
    dest.parent.mkdir(parents=True, exist_ok=True)
    os.replace(part, dest)
    return dest


def get_entry(name: str, manifests: list[str | Path] | None = None) -> ZooEntry:
    entries = load_zoo(manifests)
    if name not in entries:
        known = ", ".join(sorted(entries)) or "(none)"
        raise ZooError(f"no zoo entry named {name!r}; known: {known}")
    return entries[name]


def fetch(name: str, manifests: list[str | Path] | None = None, root: Path | None = None,
          progress: bool = True) -> Path:
    """Download (or find) every file of entry `name`; returns the path of its first file."""
    entry = get_entry(name, manifests)
    paths = [download_file(entry, f, root, progress=progress) for f in entry.files]
    return paths[0]


def verify(entry: ZooEntry, root: Path | None = None) -> Iterator[tuple[ZooFile, str]]:
    """Check cached files of an entry; yields (file, status) with status ok | missing | corrupt."""
    for zfile in entry.files:
        if urlparse(zfile.url).scheme == "hf":  # verified where huggingface_hub keeps it
            from huggingface_hub import try_to_load_from_cache

            found = try_to_load_from_cache(*_hf_repo_file(zfile.url))
            path = Path(found) if isinstance(found, str) else Path("/nonexistent")
        else:
            path = cached_path(entry, zfile, root)
        if not path.is_file():
            yield zfile, "missing"
        elif path.stat().st_size != zfile.size or sha256_of(path) != zfile.sha256:
            yield zfile, "corrupt"
        else:
            yield zfile, "ok"
