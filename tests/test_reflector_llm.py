"""Diagnosis backends: a real HTTP chat server on 127.0.0.1, a closed port, a tiny offline LM."""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
import torch

from guides_pl.openai_client import OpenAIChatClient
from guides_pl.reflector.confidence import ConfidenceTrigger, action_confidence, confidence_from_scores
from guides_pl.reflector.llm import (
    DIAGNOSTIC_INSTRUCTION,
    FallbackLLM,
    LLMError,
    LLMUnavailableError,
    LocalLLM,
    OpenAICompatibleLLM,
    TemplateLLM,
    build_diagnostic_prompt,
    make_llm,
    one_sentence,
)

TASK = "Lift the cube."
COT = "Condition: The gripper is open beside the cube.\nNext Action: Move somewhere."


class _ChatServer(ThreadingHTTPServer):
    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.requests: list[dict] = []
        self.fail_first = 0  # answer this many requests with HTTP 503 first
        self.status = 200
        self.delay_s = 0.0
        self.in_flight = self.max_in_flight = 0
        self.lock = threading.Lock()


class _Handler(BaseHTTPRequestHandler):
    server: _ChatServer

    def do_POST(self) -> None:  # noqa: N802 (http.server API)
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        srv = self.server
        with srv.lock:
            srv.requests.append({"path": self.path, "headers": dict(self.headers), "body": body})
            srv.in_flight += 1
            srv.max_in_flight = max(srv.max_in_flight, srv.in_flight)
        try:
            time.sleep(srv.delay_s)
            self._answer()
        finally:
            with srv.lock:
                srv.in_flight -= 1

    def _answer(self) -> None:
        if self.server.fail_first > 0:
            self.server.fail_first -= 1
            self.send_response(503)
            self.end_headers()
            return
        if self.server.status != 200:
            self.send_response(self.server.status)
            self.end_headers()
            self.wfile.write(b'{"error": "bad model"}')
            return
        answer = {"choices": [{"message": {"role": "assistant", "content":
                  "Where exactly is the cube relative to the gripper? It matters because..."}}]}
        data = json.dumps(answer).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def server() -> Iterator[_ChatServer]:
    srv = _ChatServer()
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_openai_compatible_request_and_one_sentence(server: _ChatServer, monkeypatch: pytest.MonkeyPatch,
                                                    caplog: pytest.LogCaptureFixture) -> None:
    url = f"http://127.0.0.1:{server.server_address[1]}/v1"
    llm = OpenAICompatibleLLM(url, "qwen2.5-7b-instruct", timeout_s=5)
    assert llm.diagnose(COT, TASK) == "Where exactly is the cube relative to the gripper?"
    req = server.requests[-1]
    assert req["path"] == "/v1/chat/completions" and req["body"]["model"] == "qwen2.5-7b-instruct"
    assert req["body"]["temperature"] == 0.0
    user = req["body"]["messages"][-1]["content"]
    assert DIAGNOSTIC_INSTRUCTION in user and TASK in user and "gripper is open beside the cube" in user
    assert "Authorization" not in req["headers"]  # nothing is sent unless configured

    monkeypatch.setenv("GUIDES_TEST_KEY", "sk-secret-123")
    keyed = OpenAICompatibleLLM(url, "m", api_key_env="GUIDES_TEST_KEY", timeout_s=5)
    with caplog.at_level(logging.DEBUG):
        keyed.diagnose(COT, TASK)
    assert server.requests[-1]["headers"]["Authorization"] == "Bearer sk-secret-123"
    assert "sk-secret" not in repr(keyed) and "sk-secret" not in keyed.name and "sk-secret" not in caplog.text


def test_openai_compatible_retries_5xx_not_4xx(server: _ChatServer) -> None:
    url = f"http://127.0.0.1:{server.server_address[1]}/v1"
    server.fail_first = 2
    assert OpenAICompatibleLLM(url, "m", max_retries=2, backoff_s=0.01).diagnose(COT, TASK).endswith("?")
    assert len(server.requests) == 3
    server.status = 404
    with pytest.raises(LLMError, match="HTTP 404"):
        OpenAICompatibleLLM(url, "m", max_retries=2, backoff_s=0.01).complete("hi")
    assert len(server.requests) == 4


def test_merged_client_sends_no_credentials_unless_configured_and_never_logs_them(
        server: _ChatServer, monkeypatch: pytest.MonkeyPatch, tmp_path, caplog: pytest.LogCaptureFixture) -> None:
    """The Reflector's backend runs on the Instructor's client: no ~/.netrc credentials, no proxy
    for a local server, the key neither in logs (retries and errors included) nor in exceptions."""
    port = server.server_address[1]
    url = f"http://127.0.0.1:{port}/v1"
    netrc = tmp_path / "netrc"
    netrc.write_text("machine 127.0.0.1 login someone password netrc-secret\nmachine localhost login x password netrc-secret\n")
    netrc.chmod(0o600)
    monkeypatch.setenv("NETRC", str(netrc))
    monkeypatch.setenv("HTTP_PROXY", f"http://127.0.0.1:{_closed_port()}")  # a dead proxy: must not be used
    monkeypatch.setenv("http_proxy", f"http://127.0.0.1:{_closed_port()}")
    monkeypatch.delenv("NO_PROXY", raising=False)
    monkeypatch.delenv("no_proxy", raising=False)
    llm = OpenAICompatibleLLM(url, "m", timeout_s=5, max_retries=0)
    assert isinstance(llm.client, OpenAIChatClient)
    assert llm.diagnose(COT, TASK).endswith("?")
    assert "Authorization" not in server.requests[-1]["headers"]

    monkeypatch.setenv("GUIDES_TEST_KEY", "sk-secret-456")
    with caplog.at_level(logging.DEBUG):
        keyed = OpenAICompatibleLLM(f"http://localhost:{port}/v1", "m", api_key_env="GUIDES_TEST_KEY",
                                    max_retries=1, backoff_s=0.01)
        server.fail_first = 1  # one retry is logged
        assert keyed.diagnose(COT, TASK).endswith("?")
        server.status = 401
        with pytest.raises(LLMError, match="HTTP 401") as err:
            keyed.complete("hi")
        server.status = 200
        unset = OpenAICompatibleLLM(url, "m", api_key_env="GUIDES_UNSET_KEY", max_retries=0)
        assert unset.diagnose(COT, TASK).endswith("?")
    assert [r["headers"].get("Authorization") for r in server.requests[-4:]] == ["Bearer sk-secret-456"] * 3 + [None]
    assert "retry 1/1" in caplog.text and "GUIDES_UNSET_KEY" in caplog.text
    for text in (caplog.text, str(err.value), repr(keyed), keyed.name, repr(keyed.client)):
        assert "sk-secret" not in text and "netrc-secret" not in text


def test_merged_client_bounds_concurrency(server: _ChatServer) -> None:
    server.delay_s = 0.05
    client = OpenAIChatClient(f"http://127.0.0.1:{server.server_address[1]}/v1", "m", concurrency=2, timeout=5)
    threads = [threading.Thread(target=client.chat, args=([{"role": "user", "content": "hi"}],)) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(server.requests) == 6 and server.max_in_flight == 2


def test_closed_port_falls_back_to_template_and_says_so(caplog: pytest.LogCaptureFixture) -> None:
    dead = OpenAICompatibleLLM(f"http://127.0.0.1:{_closed_port()}/v1", "m", timeout_s=1, max_retries=1, backoff_s=0.01)
    with pytest.raises(LLMUnavailableError, match="unreachable"):
        dead.complete("hi")
    llm = FallbackLLM(dead)
    with caplog.at_level(logging.WARNING, logger="guides_pl.reflector.llm"):
        query = llm.diagnose(COT, TASK)
        llm.diagnose(COT, TASK)  # the endpoint is skipped for retry_after_s, without a second timeout
    assert query == TemplateLLM().diagnose(COT, TASK) == "Which next action worked to lift the cube when the gripper is open beside the cube?"
    assert "unreachable" in caplog.text and "template (deterministic fallback" in caplog.text
    # one warning from the Reflector's LLM layer (the second call skips the endpoint); other
    # loggers (urllib3's retries) may add records of their own depending on earlier tests' logging setup
    ours = [r.getMessage() for r in caplog.records if r.name == "guides_pl.reflector.llm"]
    assert llm.fallbacks == 2 and len(ours) == 1, [(r.name, r.getMessage()) for r in caplog.records]


def test_tiny_offline_local_llm_plumbing(tmp_path) -> None:
    llm = LocalLLM.tiny(seed=0)
    text = llm.complete("what is the gripper doing ?", max_new_tokens=8)
    assert isinstance(text, str)
    llm.model.save_pretrained(tmp_path)  # the by-name/path route: AutoModelForCausalLM + AutoTokenizer
    llm.tokenizer.save_pretrained(tmp_path)
    again = LocalLLM(str(tmp_path))
    assert again.name == f"local({tmp_path})" and again.complete("what is the gripper doing ?", max_new_tokens=8) == text
    query = llm.diagnose(COT, TASK)  # random weights: only the plumbing is tested
    assert isinstance(query, str) and "\n" not in query
    assert isinstance(make_llm("template"), TemplateLLM)
    with pytest.raises(ValueError, match="needs model"):
        make_llm("local")
    with pytest.raises(ValueError, match="needs base_url"):
        make_llm("openai", model="m")


def test_one_sentence() -> None:
    assert one_sentence("Assistant: How far is the cube? Then grasp.") == "How far is the cube?"
    assert one_sentence('  "What is\n needed."  ') == "What is needed."
    assert one_sentence("") == ""
    assert one_sentence("<think>hmm. maybe.</think>\nIs the cube held?") == "Is the cube held?"
    cot = "I look at the scene.\nCondition: the cube is in the gripper.\n"
    assert TemplateLLM().complete(build_diagnostic_prompt(cot, TASK)) == TemplateLLM().diagnose(cot, TASK)
    assert TemplateLLM().diagnose("", TASK) == "Which next action worked at this stage of the task to lift the cube?"


def test_confidence_matches_definition_and_trigger() -> None:
    logits = torch.tensor([[[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[0.0, 5.0, 0.0], [1.0, 1.0, 1.0]]])
    probs = torch.softmax(logits, -1).amax(-1)  # (B, L)
    conf = action_confidence(logits)
    assert torch.allclose(conf, probs.mean(-1))
    mask = torch.tensor([[True, False], [False, False]])
    masked = action_confidence(logits, mask)
    assert torch.isclose(masked[0], probs[0, 0]) and torch.isnan(masked[1])
    assert torch.isclose(action_confidence(logits[0]), probs[0].mean())
    assert torch.allclose(confidence_from_scores([logits[:, 0], logits[:, 1]]), conf)
    trig = ConfidenceTrigger(tau=0.7)
    assert trig(0.5) and not trig(0.9) and trig(float("nan")) and trig(None)
    with pytest.raises(ValueError):
        ConfidenceTrigger(tau=1.5)
