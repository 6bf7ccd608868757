"""Crafted inputs for the reliability tests: pickle payloads and a loopback HTTP server.

A payload checkpoint is a real `torch.save` file whose unpickling would run `touch MARKER`; a
test passes when the marker never appears. The server binds 127.0.0.1 only."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import http.server
import os
import threading
from collections.abc import Iterator
from pathlib import Path

import torch
import yaml


class Payload:
    """What a malicious checkpoint carries: unpickling it writes the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def write_payload_checkpoint(path: Path, marker: Path, kind: str = "base-policy") -> Path:
    """A checkpoint that looks like ours (metadata, state_dict) with a payload beside it."""
    torch.save({"guides_pl": {"kind": kind, "architecture": "bc_transformer"}, "state_dict": {},
                "hyper_parameters": {"x": Payload(marker)}}, path)
    return path


@contextlib.contextmanager
def loopback_server(directory: Path) -> Iterator[str]:
    """Serve `directory` over HTTP on 127.0.0.1; yields the base URL."""

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(directory)))
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()


def zoo_manifest_for(path: Path, url: str, manifest: Path, name: str = "evil-model", sha256: str | None = None) -> Path:
    """A manifest whose entry `name` is `url` with `path`'s true size and sha256 (or `sha256`)."""
    data = path.read_bytes()
    doc = {"schema_version": 1, "entries": [{
        "name": name, "kind": "base-policy", "architecture": "bc_transformer", "tasks": ["Lift"],
        "files": [{"name": "model.ckpt", "url": url, "size": len(data), "sha256": sha256 or hashlib.sha256(data).hexdigest()}],
    }]}
    manifest.write_text(yaml.safe_dump(doc))
    return manifest


def control_experiment(name: str, base_ckpt: str | Path, data: str | Path, output_dir: str | Path) -> dict:
    """The smallest real experiment: one seed's control arm (1 epoch of a tiny base's fine-tune,
    low-dim windows of `data`), as the cache, lock and retraining tests run it."""
    return {
        "name": name, "base_ckpt": str(base_ckpt), "output_dir": str(output_dir),
        "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                 "init_args": {"paths": str(data), "frame_stack": 4, "batch_size": 16, "train_filter_key": None,
                               "valid_filter_key": None}},
        "finetune": {"eta_budget": None, "min_epochs": 1},
        "trainer": {"accelerator": "cpu", "enable_model_summary": False},
        "arms": [{"name": "control", "guidance": "none", "match_epochs": "control"}],
    }
