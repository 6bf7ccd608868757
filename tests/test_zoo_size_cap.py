"""A zoo download stops at the manifest's declared size (issue 33.2), against a real HTTP server
on 127.0.0.1 that sends far more than declared."""

from __future__ import annotations

import hashlib
import http.server
import logging
import threading
from pathlib import Path

import pytest
import yaml

from guides_pl.cli import main as cli_main
from guides_pl.zoo.download import ZooError, fetch

PAYLOAD = bytes(range(256)) * 64  # 16 KiB: the real file
EXCESS = 20 << 20  # the server then sends 20 MB more


class _Oversized(http.server.BaseHTTPRequestHandler):
    def log_message(self, *args) -> None:
        pass

    def do_GET(self) -> None:
        self.send_response(200)
        self.send_header("Content-Length", str(len(PAYLOAD) + EXCESS))
        self.end_headers()
        try:
            self.wfile.write(PAYLOAD)
            junk = b"\0" * (1 << 20)
            for _ in range(EXCESS // len(junk)):
                self.wfile.write(junk)
        except (BrokenPipeError, ConnectionResetError):
            pass


@pytest.fixture
def oversized_url():
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Oversized)
    srv.daemon_threads = True
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/model.bin"
    srv.shutdown()
    srv.server_close()


def _manifest(tmp_path: Path, url: str, size: int, sha: str) -> Path:
    doc = {"schema_version": 1, "entries": [{
        "name": "demo-model", "kind": "base-policy", "architecture": "bc_transformer", "tasks": ["Lift"],
        "files": [{"name": "model.bin", "url": url, "size": size, "sha256": sha}],
    }]}
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _all_files(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file()]


def test_a_server_sending_more_than_declared_is_cut_at_the_size(tmp_path, oversized_url, caplog):
    man = _manifest(tmp_path, oversized_url, len(PAYLOAD), hashlib.sha256(PAYLOAD).hexdigest())
    with caplog.at_level(logging.WARNING, logger="guides_pl.zoo.download"):
        path = fetch("demo-model", [man], root=tmp_path / "cache", progress=False)
    assert path.read_bytes() == PAYLOAD  # the declared bytes, verified; the 20 MB never written
    assert [p.stat().st_size for p in _all_files(tmp_path / "cache")] == [len(PAYLOAD)]
    said = [r.getMessage() for r in caplog.records if "more than the manifest's size" in r.getMessage()]
    assert len(said) == 1 and "\n" not in said[0]


def test_the_issue_case_size_1000_against_20_mb_keeps_no_part(tmp_path, oversized_url, capsys):
    """The manifest says 1,000 bytes with another file's sha: refused, nothing oversized kept."""
    man = _manifest(tmp_path, oversized_url, 1000, "0" * 64)
    with pytest.raises(ZooError, match="cut at the manifest's size of 1000 bytes"):
        fetch("demo-model", [man], root=tmp_path / "cache", progress=False)
    assert _all_files(tmp_path / "cache") == []  # no 20 MB .part, no 1,000-byte one either


def test_a_rerun_after_the_cut_resumes_nothing_oversized(tmp_path, oversized_url):
    man = _manifest(tmp_path, oversized_url, len(PAYLOAD), hashlib.sha256(PAYLOAD).hexdigest())
    for _ in range(2):
        path = fetch("demo-model", [man], root=tmp_path / "cache", progress=False)
    assert path.read_bytes() == PAYLOAD


def test_a_local_file_longer_than_declared_is_cut_too(tmp_path):
    src = tmp_path / "big.bin"
    src.write_bytes(PAYLOAD + b"x" * 100_000)
    man = _manifest(tmp_path, "big.bin", 1000, "0" * 64)
    with pytest.raises(ZooError, match="cut at the manifest's size"):
        fetch("demo-model", [man], root=tmp_path / "cache", progress=False)
    assert _all_files(tmp_path / "cache") == []


def test_zoo_download_cli_says_it_in_one_line(tmp_path, oversized_url, capsys, monkeypatch):
    man = _manifest(tmp_path, oversized_url, 1000, "0" * 64)
    monkeypatch.setenv("GUIDES_PL_CACHE", str(tmp_path / "cache"))
    rc = cli_main(["zoo", "--manifest", str(man), "download", "demo-model"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "cut at the manifest's size of 1000 bytes" in err[0]
    assert _all_files(tmp_path / "cache") == []


# ------------------------------------------------------------------ fuzz: any length against any size

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


class _Body(http.server.BaseHTTPRequestHandler):
    """Sends `server.body`, announcing `server.announce` bytes (a lying Content-Length or none)."""

    def log_message(self, *args) -> None:
        pass

    def do_GET(self) -> None:
        body, announce = self.server.body, self.server.announce  # type: ignore[attr-defined]
        self.send_response(200)
        if announce is not None:
            self.send_header("Content-Length", str(announce))
        self.end_headers()
        try:
            self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            pass
        self.close_connection = True


@pytest.fixture(scope="module")
def body_server():
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Body)
    srv.daemon_threads = True
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    yield srv
    srv.shutdown()
    srv.server_close()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(size=st.integers(0, 3000), extra=st.integers(-3000, 200_000), announce=st.sampled_from(["true", "none", "lie"]),
       right_sha=st.booleans())
def test_fuzz_any_body_against_any_declared_size(tmp_path_factory, body_server, size, extra, announce, right_sha):
    """Fuzz: whatever the server sends (shorter, exact, longer; any Content-Length), the cache
    holds the verified declared bytes or nothing, and no file in it is ever longer than declared."""
    body = (PAYLOAD * 20)[: max(0, size + extra)]
    body_server.body = body
    body_server.announce = {"true": len(body), "none": None, "lie": size}[announce]
    root = tmp_path_factory.mktemp("fz")
    sha = hashlib.sha256(body[:size]).hexdigest() if right_sha else "0" * 64
    man = _manifest(root, f"http://127.0.0.1:{body_server.server_address[1]}/m.bin", size, sha)
    try:
        path = fetch("demo-model", [man], root=root / "cache", progress=False)
    except ZooError as err:
        assert "\n" not in str(err)
        assert all(p.stat().st_size <= size for p in _all_files(root / "cache"))
        assert not (root / "cache" / "demo-model" / "model.bin").exists()
    else:
        assert len(body) >= size and right_sha and path.read_bytes() == body[:size]
        assert [p.stat().st_size for p in _all_files(root / "cache")] == [size]


def test_an_empty_file_is_fetched_even_from_a_server_sending_more(tmp_path, oversized_url):
    """Found by the fuzz test: a size-0 entry raised FileNotFoundError (no `.part` was made)."""
    man = _manifest(tmp_path, oversized_url, 0, hashlib.sha256(b"").hexdigest())
    assert fetch("demo-model", [man], root=tmp_path / "cache", progress=False).read_bytes() == b""
