"""VLM labeler against a real OpenAI-format HTTP server on 127.0.0.1 (started by the test)."""

from __future__ import annotations

import json
import re
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import h5py
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_instructor_labelers import _scripted_lift, _write_hdf5  # noqa: E402

from guides_pl.instructor.demo_io import read_labels  # noqa: E402
from guides_pl.instructor.label_cli import main as label_main  # noqa: E402
from guides_pl.openai_client import OpenAIChatClient  # noqa: E402


class _Server:
    """Answers /v1/chat/completions: a good label when the prompt's motion goes up, garbage when
    it goes down, HTTP 500 on the first try of every 7th request (to exercise retries)."""

    def __init__(self) -> None:
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        self.in_flight = 0
        self.max_in_flight = 0
        self.lock = threading.Lock()
        self.count = 0
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a: object) -> None:  # quiet
                pass

            def do_POST(self) -> None:  # noqa: N802
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with outer.lock:
                    outer.count += 1
                    k = outer.count
                    outer.requests.append(body)
                    outer.headers.append(dict(self.headers))
                    outer.in_flight += 1
                    outer.max_in_flight = max(outer.max_in_flight, outer.in_flight)
                time.sleep(0.01)
                try:
                    if k % 7 == 0:
                        self.send_response(500)
                        self.end_headers()
                        return
                    text = "".join(p.get("text", "") for p in body["messages"][0]["content"] if p["type"] == "text")
                    dz = float(re.search(r"dz ([+-][0-9.]+)", text).group(1))
                    answer = ("Condition: The gripper holds the cube.\nNext Action: Lift the cube." if dz > 0
                              else "\u2603 lorem ipsum, no fields here")
                    out = json.dumps({"choices": [{"index": 0, "message": {"role": "assistant", "content": answer}}]})
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.end_headers()
                    self.wfile.write(out.encode())
                finally:
                    with outer.lock:
                        outer.in_flight -= 1

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self) -> _Server:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture()
def labeled_copy(tmp_path: Path) -> Path:
    obs, _ = _scripted_lift(n_approach=6, n_descend=6, n_grasp=4, n_lift=6)
    rng = np.random.default_rng(0)
    obs["agentview_image"] = rng.integers(0, 255, (len(obs["robot0_eef_pos"]), 16, 16, 3), dtype=np.uint8)
    return _write_hdf5(tmp_path / "v.hdf5", [obs, obs])


def test_vlm_labeler_over_http(labeled_copy: Path, capsys: pytest.CaptureFixture[str], monkeypatch) -> None:
    monkeypatch.setenv("FAKE_KEY_ENV", "sk-test-secret")
    with _Server() as srv:
        argv = ["--data", str(labeled_copy), "--labeler", "vlm", "--endpoint", srv.url, "--model", "test-vlm",
                "--image-key", "agentview_image", "--concurrency", "3", "--api-key-env", "FAKE_KEY_ENV"]
        assert label_main(argv) == 0
        out = capsys.readouterr().out
        n_req = len(srv.requests)
        assert srv.max_in_flight <= 3
        first = srv.requests[0]
        parts = first["messages"][0]["content"]
        assert first["model"] == "test-vlm"
        assert any(p["type"] == "image_url" and p["image_url"]["url"].startswith("data:image/png;base64,") for p in parts)
        assert "Ground-Truth Motion" in "".join(p.get("text", "") for p in parts)
        assert srv.headers[0]["Authorization"] == "Bearer sk-test-secret"
        assert "sk-test-secret" not in out
        # resumable: a second run skips both demos, sends nothing
        assert label_main(argv) == 0
        assert len(srv.requests) == n_req
        assert "skipping 2 demos" in capsys.readouterr().out
    cond, act, ok = read_labels(labeled_copy, "demo_0")
    assert ok.any() and not ok.all()
    assert all(a == "Lift the cube." for a, k in zip(act, ok, strict=True) if k)
    assert all(a == "" and c == "" for c, a, k in zip(cond, act, ok, strict=True) if not k)  # garbage is not a label
    n_bad = int((~ok).sum())
    assert f"unparsed  {2 * n_bad:>7}" in out
    with h5py.File(labeled_copy) as f:
        assert f["data/demo_0/instructions"].attrs["labeler"] == "vlm:test-vlm"
    assert not labeled_copy.with_name(labeled_copy.name + ".label-journal.jsonl").exists()


def test_client_retries_then_gives_up() -> None:
    with _Server() as srv:
        client = OpenAIChatClient(srv.url, "m", concurrency=1, max_retries=1, backoff=0.01)
        msgs = [{"role": "user", "content": [{"type": "text", "text": "dz +0.5, x"}]}]
        answers = client.complete_many([msgs] * 8)
        assert all(a and "Lift" in a for a in answers)  # the 7th request's 500 was retried
        assert client.stats["retries"] == 1
        assert "secret" not in repr(client)
    dead = OpenAIChatClient("http://127.0.0.1:9/v1", "m", max_retries=1, backoff=0.01, timeout=1)
    assert dead.complete(msgs) is None and dead.stats["failures"] == 1


def test_local_transformers_vlm_garbage_is_counted_unparsed(labeled_copy: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """An untrained tiny VLM as the local stage-1 labeler answers noise: every queried step is
    unparsed, counted, and stored as parsed=False with empty strings."""
    import torch

    from guides_pl.instructor.inference import Instructor
    from guides_pl.instructor.models import build_tiny_vlm

    torch.manual_seed(0)
    model, processor = build_tiny_vlm(image_size=16, vision_hidden=32, vision_layers=1, text_hidden=32, text_layers=1)
    Instructor(model, processor, meta={"base_model": "tiny"}).save_pretrained(tmp_path / "untrained")
    argv = ["--data", str(labeled_copy), "--labeler", "vlm", "--local-model", str(tmp_path / "untrained"),
            "--every", "6", "--max-tokens", "6"]
    assert label_main(argv) == 0
    n_steps = 2 * len(read_labels(labeled_copy, "demo_0")[2])
    assert f"unparsed  {n_steps:>7}" in capsys.readouterr().out
    cond, act, ok = read_labels(labeled_copy, "demo_1")
    assert not ok.any() and set(act) == {""} and set(cond) == {""}
