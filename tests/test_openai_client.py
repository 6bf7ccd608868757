"""The shared OpenAI-compatible client against a real HTTP server on 127.0.0.1 (http.server in a
thread): Retry-After honoured, backoff with jitter, clear errors for bodies that do not parse."""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from urllib3.exceptions import NewConnectionError

from guides_pl.openai_client import ChatError, ChatUnavailableError, OpenAIChatClient

MSGS = [{"role": "user", "content": "hi"}]
OK = json.dumps({"choices": [{"message": {"role": "assistant", "content": "hello"}}]}).encode()


class _Server(ThreadingHTTPServer):
    """Answers each POST with the next scripted `(status, body, headers)`; then 200 OK."""

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.script: list[tuple[int, bytes, dict[str, str]]] = []
        self.times: list[float] = []
        self.lock = threading.Lock()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/v1"


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def do_POST(self) -> None:  # noqa: N802 (http.server API)
        self.rfile.read(int(self.headers["Content-Length"]))
        with self.server.lock:
            self.server.times.append(time.monotonic())
            status, body, headers = self.server.script.pop(0) if self.server.script else (200, OK, {})
        self.send_response(status)
        for k, v in {"Content-Type": "application/json", **headers}.items():
            self.send_header(k, v)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def server() -> Iterator[_Server]:
    srv = _Server()
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()
    thread.join(timeout=10)


def test_429_with_retry_after_then_200(server: _Server, caplog: pytest.LogCaptureFixture) -> None:
    server.script = [(429, b'{"error": "slow down"}', {"Retry-After": "1"})]
    client = OpenAIChatClient(server.url, "m", max_retries=2, backoff=0.01, timeout=10)
    with caplog.at_level(logging.INFO, logger="guides_pl.openai_client"):
        assert client.chat(MSGS) == "hello"
    first, second = server.times
    assert second - first >= 0.95  # the server's 1 s, not the 0.01 s backoff
    assert client.stats == {"requests": 2, "retries": 1, "failures": 0}
    assert "HTTP 429, Retry-After 1s, retry 1/2 in 1.0s" in caplog.text
    assert not [r for r in caplog.records if r.name.startswith("urllib3")]  # our retries are logged once, by us


def test_retry_after_is_capped_and_read_as_an_http_date(server: _Server) -> None:
    from email.utils import formatdate

    server.script = [(503, b"", {"Retry-After": "3600"}), (429, b"", {"Retry-After": formatdate(time.time() + 3600, usegmt=True)})]
    client = OpenAIChatClient(server.url, "m", max_retries=2, backoff=5.0, max_retry_after=0.2, timeout=10)
    t0 = time.monotonic()
    assert client.chat(MSGS) == "hello"
    assert time.monotonic() - t0 < 3 and len(server.times) == 3  # 2 x 0.2 s, not an hour, not the 5 s backoff


def test_retryable_status_spent_names_the_url_and_the_last_status(server: _Server) -> None:
    server.script = [(503, b"busy", {})] * 3
    client = OpenAIChatClient(server.url, "m", max_retries=2, backoff=0.01, timeout=10)
    with pytest.raises(ChatUnavailableError, match=r"/v1/chat/completions: unreachable after 3 tries \(last: HTTP 503\)"):
        client.chat(MSGS)
    assert len(server.times) == 3 and client.stats == {"requests": 3, "retries": 2, "failures": 1}
    server.script = [(400, b'{"error": "bad request"}', {})]
    with pytest.raises(ChatError, match="HTTP 400") as err:  # not retryable: one try
        client.chat(MSGS)
    assert not isinstance(err.value, ChatUnavailableError) and len(server.times) == 4


def test_backoff_doubles_with_jitter(server: _Server) -> None:
    server.script = [(500, b"", {})] * 3
    client = OpenAIChatClient(server.url, "m", max_retries=3, backoff=0.2, timeout=10)
    assert client.chat(MSGS) == "hello"
    gaps = [b - a for a, b in zip(server.times, server.times[1:], strict=False)]
    # retry n waits 0.2 * 2**(n-1) plus a jitter in [0, 0.2)
    for n, gap in enumerate(gaps, 1):
        assert 0.2 * 2 ** (n - 1) - 0.01 <= gap < 0.2 * 2 ** (n - 1) + 0.2 + 0.25, gaps
    retry = client._retry().increment("POST", "/v1/chat/completions", error=NewConnectionError(None, "refused"))
    waits = {retry.get_backoff_time() for _ in range(50)}
    assert len(waits) > 40 and all(0.2 <= w < 0.4 for w in waits)  # jittered, not one fixed delay


def test_malformed_json_is_a_clear_error_naming_the_url(server: _Server) -> None:
    client = OpenAIChatClient(server.url, "m", max_retries=3, backoff=0.01, timeout=10)
    server.script = [(200, b'{"choices": [{"message": {"content": "half a bo', {})]
    with pytest.raises(ChatError, match=rf"{server.url}/chat/completions: malformed response body \(status 200\): "
                                        r"not JSON") as err:
        client.chat(MSGS)
    assert not isinstance(err.value, ChatUnavailableError) and len(server.times) == 1  # not retried
    server.script = [(200, b'{"choices": []}', {})]
    with pytest.raises(ChatError, match=r"no field choices\[0\]\.message\.content"):
        client.chat(MSGS)
    assert client.complete(MSGS) == "hello"  # the next answer is read normally
    server.script = [(200, b"<html>oops</html>", {})]
    assert client.complete(MSGS) is None and client.stats["failures"] == 3


def test_closed_port_is_unavailable_after_the_retries() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    client = OpenAIChatClient(f"http://127.0.0.1:{port}/v1", "m", max_retries=2, backoff=0.01, timeout=2)
    with pytest.raises(ChatUnavailableError, match=rf"127.0.0.1:{port}/v1/chat/completions: unreachable after 3 tries "
                                                   r"\(last: NewConnectionError\)"):
        client.chat(MSGS)
    assert client.stats == {"requests": 3, "retries": 2, "failures": 1}
