"""Zoo downloads against a real HTTP server on 127.0.0.1 started by the test."""

from __future__ import annotations

import hashlib
import http.server
import io
import tarfile
import threading
import time
from pathlib import Path

import pytest
import yaml

from guides_pl.zoo.archive import UnsafeArchiveError, safe_extract
from guides_pl.zoo.download import ZooError, download_file, fetch
from guides_pl.zoo.manifest import ManifestError, load_manifest

PAYLOAD = bytes(range(256)) * 4096  # 1 MiB


class _Handler(http.server.BaseHTTPRequestHandler):
    """Serves PAYLOAD at /good, with Range support; /truncated cuts the body; /slow stalls."""

    def log_message(self, *args) -> None:  # keep test output clean
        pass

    def do_GET(self) -> None:
        # recorded first: the client may finish reading before this handler returns
        self.server.requests.append((self.path, self.headers.get("Range")))  # type: ignore[attr-defined]
        if self.path == "/missing":
            self.send_error(404)
            return
        if self.path == "/slow":
            time.sleep(3)
        start = 0
        rng = self.headers.get("Range")
        if rng and self.path == "/good":
            start = int(rng.split("=")[1].split("-")[0])
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(PAYLOAD) - 1}/{len(PAYLOAD)}")
        else:
            self.send_response(200)
        body = PAYLOAD[start:]
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if self.path == "/truncated":
            body = body[: len(body) // 2]
        try:
            self.wfile.write(body)
        except BrokenPipeError:
            pass


@pytest.fixture
def server():
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    srv.requests = []  # type: ignore[attr-defined]
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}", srv
    srv.shutdown()
    srv.server_close()


def _manifest(tmp_path: Path, url: str, sha: str | None = None, name: str = "model.bin") -> Path:
    sha = sha or hashlib.sha256(PAYLOAD).hexdigest()
    doc = {
        "schema_version": 1,
        "entries": [
            {
                "name": "demo-model",
                "kind": "base-policy",
                "architecture": "bc_transformer",
                "tasks": ["Lift"],
                "files": [{"name": name, "url": url, "size": len(PAYLOAD), "sha256": sha}],
            }
        ],
    }
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _cache_files(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file() and ".incomplete" not in p.parts]


def test_good_download_verifies_and_caches(tmp_path, server):
    url, _ = server
    man = _manifest(tmp_path, f"{url}/good")
    path = fetch("demo-model", [man], root=tmp_path / "cache", progress=False)
    assert path.read_bytes() == PAYLOAD
    assert path == (tmp_path / "cache" / "demo-model" / "model.bin").resolve()


def test_resume_uses_range_request(tmp_path, server):
    url, srv = server
    man = _manifest(tmp_path, f"{url}/good")
    entry = load_manifest(man)["demo-model"]
    part_dir = tmp_path / "cache" / ".incomplete"
    part_dir.mkdir(parents=True)
    (part_dir / f"{entry.files[0].sha256}.part").write_bytes(PAYLOAD[:300_000])
    path = download_file(entry, entry.files[0], root=tmp_path / "cache", progress=False)
    assert path.read_bytes() == PAYLOAD
    assert srv.requests[-1] == ("/good", "bytes=300000-")


def test_truncated_download_errors_and_leaves_no_file(tmp_path, server):
    url, _ = server
    man = _manifest(tmp_path, f"{url}/truncated")
    with pytest.raises(ZooError, match="truncated|connection"):
        fetch("demo-model", [man], root=tmp_path / "cache", progress=False)
    assert _cache_files(tmp_path / "cache") == []


def test_wrong_checksum_is_refused_and_deleted(tmp_path, server):
    url, _ = server
    man = _manifest(tmp_path, f"{url}/good", sha="0" * 64)
    with pytest.raises(ZooError, match="does not match"):
        fetch("demo-model", [man], root=tmp_path / "cache", progress=False)
    assert list((tmp_path / "cache").rglob("*.part")) == []
    assert _cache_files(tmp_path / "cache") == []


def test_404_is_a_clear_error(tmp_path, server):
    url, _ = server
    man = _manifest(tmp_path, f"{url}/missing")
    with pytest.raises(ZooError, match="404"):
        fetch("demo-model", [man], root=tmp_path / "cache", progress=False)
    assert _cache_files(tmp_path / "cache") == []


def test_slow_server_times_out(tmp_path, server):
    url, _ = server
    entry = load_manifest(_manifest(tmp_path, f"{url}/slow"))["demo-model"]
    with pytest.raises(ZooError, match="timed out"):
        download_file(entry, entry.files[0], root=tmp_path / "cache", timeout=0.5, progress=False)
    assert _cache_files(tmp_path / "cache") == []


def test_relative_path_entry_shipped_with_manifest(tmp_path):
    (tmp_path / "files").mkdir()
    (tmp_path / "files" / "m.bin").write_bytes(PAYLOAD)
    man = _manifest(tmp_path, "files/m.bin")
    assert fetch("demo-model", [man], root=tmp_path / "cache", progress=False).read_bytes() == PAYLOAD


@pytest.mark.parametrize("bad_name", ["../evil.bin", "/etc/passwd", "a/../../b"])
def test_entry_pointing_outside_cache_is_refused(tmp_path, bad_name):
    with pytest.raises(ManifestError, match="outside the cache"):
        load_manifest(_manifest(tmp_path, "files/m.bin", name=bad_name))


@pytest.mark.parametrize("bad_url", ["../../../../etc/hostname", "/etc/hostname", "files/../../x.bin"])
def test_a_relative_url_outside_the_manifest_folder_is_refused(tmp_path, bad_url):
    """`url: ../../../../etc/hostname` was copied into the cache when its sha matched."""
    with pytest.raises(ManifestError, match="field 'url' .* points outside the manifest's folder"):
        load_manifest(_manifest(tmp_path, bad_url))
    assert not (tmp_path / "cache").exists()


def test_manifest_errors_name_file_and_field(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("schema_version: 1\nentries:\n  - name: x\n    kind: policy\n")
    with pytest.raises(ManifestError) as err:
        load_manifest(path)
    assert str(path) in str(err.value) and "kind" in str(err.value)
    path.write_text("schema_version: 1\nentries: [\n")
    with pytest.raises(ManifestError, match="not valid YAML"):
        load_manifest(path)


def _tar_with(tmp_path: Path, name: str) -> Path:
    path = tmp_path / "bundle.tar.gz"
    with tarfile.open(path, "w:gz") as tf:
        info = tarfile.TarInfo(name)
        info.size = 3
        tf.addfile(info, io.BytesIO(b"abc"))
    return path


def test_safe_extract_rejects_escaping_members(tmp_path):
    with pytest.raises(UnsafeArchiveError):
        safe_extract(_tar_with(tmp_path, "../escape.txt"), tmp_path / "out")
    assert not (tmp_path / "escape.txt").exists()
    with pytest.raises(UnsafeArchiveError):
        safe_extract(_tar_with(tmp_path, "/abs.txt"), tmp_path / "out")
    good = safe_extract(_tar_with(tmp_path, "ok/inside.txt"), tmp_path / "out")
    assert good[0].read_bytes() == b"abc"


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_yaml_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=st.dictionaries(st.sampled_from(["schema_version", "entries", "x"]), _yaml_values, max_size=3)
       | _yaml_values, raw=st.text(max_size=60))
def test_manifest_loader_fuzz_only_raises_manifest_error(tmp_path_factory, doc, raw):
    """Any document (structured or raw text) loads or fails with a ManifestError, nothing else."""
    path = tmp_path_factory.mktemp("fuzz") / "m.yaml"
    for text in (yaml.safe_dump(doc), raw):
        path.write_text(text)
        try:
            load_manifest(path)
        except ManifestError as err:
            assert str(path.resolve()) in str(err)


_good_file = {"name": "m.bin", "url": "files/m.bin", "size": 3, "sha256": "a" * 64}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(overrides=st.dictionaries(
    st.sampled_from(["name", "kind", "architecture", "tasks", "files", "epochs", "metrics", "card", "description"]),
    _yaml_values, max_size=3))
def test_manifest_entry_fuzz(tmp_path_factory, overrides):
    """A nearly valid entry with random fields: a valid entry or a ManifestError naming the field."""
    entry = {"name": "e", "kind": "guidance", "architecture": "aem", "tasks": ["Lift"], "files": [_good_file]}
    entry.update(overrides)
    path = tmp_path_factory.mktemp("fuzz") / "m.yaml"
    path.write_text(yaml.safe_dump({"schema_version": 1, "entries": [entry]}))
    try:
        entries = load_manifest(path)
    except ManifestError as err:
        assert str(path.resolve()) in str(err)
        return
    e = next(iter(entries.values()))
    assert isinstance(e.epochs, int | None) and isinstance(e.card, str | None)
    e.card_text()
