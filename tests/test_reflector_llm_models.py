"""The Reflector's LLM backends on a real model family: a tiny Qwen2ForCausalLM with a tokenizer
trained here, saved to a folder and loaded the way a 7B would be; and an OpenAI-compatible
loopback server (127.0.0.1 only, in a thread, bounded) that answers with that model."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from email.utils import formatdate
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
import torch

from guides_pl.instructor.family_configs import save_tiny_causal_lm
from guides_pl.reflector.llm import (
    FallbackLLM,
    LLMError,
    LLMUnavailableError,
    LocalLLM,
    OpenAICompatibleLLM,
    TemplateLLM,
    make_llm,
)

TASK = "Lift the cube."
COT = "Condition: The gripper is open beside the cube.\nNext Action: Move somewhere."
PROMPT = "what is still needed to lift the cube ?"
MAX_REQUESTS = 32  # the server answers 503 beyond this: a runaway retry loop cannot spin forever
MAX_BODY = 1 << 20


@pytest.fixture(scope="module")
def lm_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_tiny_causal_lm(tmp_path_factory.mktemp("tiny_qwen2") / "qwen2")


class _ModelServer(ThreadingHTTPServer):
    """`POST /v1/chat/completions` answered by the tiny model (greedy, its chat template), or by
    the next scripted misbehaviour: ("429", retry_after), ("sleep", seconds), "malformed",
    "stream"."""

    daemon_threads = True

    def __init__(self, folder: Path) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        from transformers import AutoModelForCausalLM, AutoTokenizer

        self.tok = AutoTokenizer.from_pretrained(folder)
        self.model = AutoModelForCausalLM.from_pretrained(folder, dtype=torch.float32).eval()
        self.script: list = []
        self.requests: list[dict] = []
        self.lock = threading.Lock()

    def answer(self, messages: list[dict], max_tokens: int) -> tuple[str, int, int]:
        ids = self.tok.apply_chat_template(messages, add_generation_prompt=True, return_tensors="pt",
                                           return_dict=True)["input_ids"]
        with torch.inference_mode():
            out = self.model.generate(input_ids=ids, attention_mask=torch.ones_like(ids), do_sample=False,
                                      max_new_tokens=min(int(max_tokens), 64), pad_token_id=self.tok.pad_token_id)
        new = out[0, ids.shape[1]:]
        return self.tok.decode(new, skip_special_tokens=True), ids.shape[1], len(new)


class _Handler(BaseHTTPRequestHandler):
    server: _ModelServer

    def do_POST(self) -> None:  # noqa: N802 (http.server API)
        srv = self.server
        n = int(self.headers.get("Content-Length", 0))
        if self.path != "/v1/chat/completions" or n > MAX_BODY:
            return self._send(404 if n <= MAX_BODY else 413, b'{"error": "no"}')
        body = json.loads(self.rfile.read(n))
        with srv.lock:
            srv.requests.append({"t": time.monotonic(), "body": body})
            action = srv.script.pop(0) if srv.script else "ok"
            if len(srv.requests) > MAX_REQUESTS:
                action = "over"
        if action == "over":
            return self._send(503, b'{"error": "request budget of the test server spent"}')
        if isinstance(action, tuple) and action[0] == "429":
            return self._send(429, b'{"error": "rate limited"}', {"Retry-After": action[1]})
        if isinstance(action, tuple) and action[0] == "sleep":
            time.sleep(min(action[1], 5.0))
        if action == "malformed":
            return self._send(200, b'{"choices": [{"message": {"content": "half a bo')
        if action == "stream":
            chunk = {"choices": [{"delta": {"content": "hi"}}]}
            return self._send(200, f"data: {json.dumps(chunk)}\n\ndata: [DONE]\n\n".encode(),
                              {"Content-Type": "text/event-stream"})
        text, n_prompt, n_new = srv.answer(body["messages"], body.get("max_tokens", 16))
        reply = {"id": f"chatcmpl-{len(srv.requests)}", "object": "chat.completion", "created": int(time.time()),
                 "model": body["model"], "choices": [{"index": 0, "finish_reason": "length",
                                                      "message": {"role": "assistant", "content": text}}],
                 "usage": {"prompt_tokens": n_prompt, "completion_tokens": n_new, "total_tokens": n_prompt + n_new}}
        self._send(200, json.dumps(reply).encode())

    def _send(self, status: int, data: bytes, headers: dict | None = None) -> None:
        try:
            self.send_response(status)
            for k, v in {"Content-Type": "application/json", **(headers or {})}.items():
                self.send_header(k, v)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):  # the client timed out and left
            pass

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture(scope="module")
def server(lm_dir: Path) -> Iterator[_ModelServer]:
    srv = _ModelServer(lm_dir)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()
    thread.join(timeout=10)


@pytest.fixture
def fresh(server: _ModelServer) -> _ModelServer:
    with server.lock:
        server.script.clear()
        server.requests.clear()
    return server


def _url(srv: _ModelServer) -> str:
    return f"http://127.0.0.1:{srv.server_address[1]}/v1"


def test_local_backend_loads_the_saved_folder_like_a_7b(lm_dir: Path) -> None:
    from transformers import AutoTokenizer

    llm = LocalLLM(str(lm_dir))  # AutoTokenizer + AutoModelForCausalLM.from_pretrained, as for a 7B
    assert type(llm.model).__name__ == "Qwen2ForCausalLM" and type(llm.tokenizer).__name__ == "Qwen2Tokenizer"
    assert llm.name == f"local({lm_dir})"
    rendered = AutoTokenizer.from_pretrained(lm_dir).apply_chat_template(
        [{"role": "user", "content": PROMPT}], tokenize=False, add_generation_prompt=True)
    assert rendered.startswith("<|im_start|>system\n") and rendered.endswith("<|im_start|>assistant\n")
    text = llm.complete(PROMPT, max_new_tokens=8)
    assert isinstance(text, str) and llm.complete(PROMPT, max_new_tokens=8) == text  # greedy: deterministic
    wrapped = make_llm("local", model=str(lm_dir))
    assert isinstance(wrapped, FallbackLLM) and isinstance(wrapped.primary, LocalLLM)
    query = wrapped.diagnose(COT, TASK)  # random weights: a string either way (the template if empty)
    assert isinstance(query, str) and query and "\n" not in query


def test_openai_backend_gets_the_models_answer_without_streaming(fresh: _ModelServer, lm_dir: Path) -> None:
    remote = OpenAICompatibleLLM(_url(fresh), "tiny-qwen2", timeout_s=30, system_prompt=None)
    got = remote.complete(PROMPT, max_new_tokens=8)
    assert got == LocalLLM(str(lm_dir)).complete(PROMPT, max_new_tokens=8)  # same model, same template
    (req,) = fresh.requests
    assert req["body"]["stream"] is False and req["body"]["max_tokens"] == 8
    assert req["body"]["messages"] == [{"role": "user", "content": PROMPT}]


def test_429_waits_for_retry_after(fresh: _ModelServer) -> None:
    from guides_pl.openai_client import _retry_after

    fresh.script = [("429", "1")]
    llm = OpenAICompatibleLLM(_url(fresh), "m", timeout_s=30, max_retries=2, backoff_s=0.01)
    assert isinstance(llm.complete(PROMPT, max_new_tokens=4), str)
    first, second = fresh.requests
    assert second["t"] - first["t"] >= 0.95  # the server's 1 s, not the 0.01 s backoff
    assert llm.client.stats["retries"] == 1
    # an HTTP date works too; a wait longer than max_retry_after is capped
    assert 5 < _retry_after(formatdate(time.time() + 10, usegmt=True)) <= 10
    assert _retry_after("soon") is None and _retry_after("-3") == 0.0
    fresh.script = [("429", "3600")]
    llm.client.max_retry_after = 0.2
    t0 = time.monotonic()
    llm.complete(PROMPT, max_new_tokens=4)
    assert time.monotonic() - t0 < 20


def test_timeout_is_bounded_and_falls_back(fresh: _ModelServer) -> None:
    fresh.script = [("sleep", 2.0), ("sleep", 2.0)]
    llm = OpenAICompatibleLLM(_url(fresh), "m", timeout_s=0.3, max_retries=1, backoff_s=0.01)
    t0 = time.monotonic()
    with pytest.raises(LLMUnavailableError, match="Timeout"):
        llm.complete(PROMPT)
    assert time.monotonic() - t0 < 1.5 and len(fresh.requests) == 2
    fresh.script = [("sleep", 2.0), ("sleep", 2.0)]
    fb = FallbackLLM(llm)
    assert fb.diagnose(COT, TASK) == TemplateLLM().diagnose(COT, TASK) and fb.fallbacks == 1


def test_malformed_or_streamed_body_is_a_clean_error_not_retried(fresh: _ModelServer,
                                                                 caplog: pytest.LogCaptureFixture) -> None:
    llm = OpenAICompatibleLLM(_url(fresh), "m", timeout_s=30, max_retries=3, backoff_s=0.01)
    fresh.script = ["malformed"]
    with pytest.raises(LLMError, match="malformed response body") as err:
        llm.complete(PROMPT)
    assert not isinstance(err.value, LLMUnavailableError) and len(fresh.requests) == 1
    fresh.script = ["stream"]
    with pytest.raises(LLMError, match="streamed"):
        llm.complete(PROMPT)
    # behind the fallback, one bad body costs one template answer, not the rollout
    fresh.script = ["malformed"]
    fb = FallbackLLM(llm)
    with caplog.at_level("WARNING", logger="guides_pl.reflector.llm"):
        assert fb.diagnose(COT, TASK) == TemplateLLM().diagnose(COT, TASK)
    assert "no usable answer" in caplog.text and fb.fallbacks == 1
    fb.complete(PROMPT, 4)
    assert len(fresh.requests) == 4  # the endpoint was not marked down: the next call reached it
