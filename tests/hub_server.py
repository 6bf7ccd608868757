"""A loopback Hugging Face Hub for tests: a real `http.server` in a thread, answering the requests
huggingface_hub's client makes (pointed at it with `HF_ENDPOINT`).

Downloads: `HEAD`/`GET /{owner}/{repo}/resolve/{revision}/{file}` with the headers `hf_hub_download`
reads (`X-Repo-Commit`, `ETag`, `Content-Length`). Uploads (`HfApi.create_repo`, `upload_folder`):
`POST /api/repos/create`, `POST /api/validate-yaml` (the card's metadata must parse), `POST /api/models/{repo}/preupload/{revision}` (every file "regular", so
its bytes travel base64 in the commit) and `POST /api/models/{repo}/commit/{revision}` (the NDJSON
commit payload). Every request is logged in `HubServer.requests` as (method, path).
"""

from __future__ import annotations

import base64
import hashlib
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlparse

import yaml


class HubServer:
    """Repos are `{repo_id: {path: bytes}}` at one commit each (a new commit replaces the files it names)."""

    def __init__(self) -> None:
        self.repos: dict[str, dict[str, bytes]] = {}
        self.commits: dict[str, str] = {}
        self.requests: list[tuple[str, str]] = []
        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), _handler(self))
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self._httpd.server_address[1]}"

    def add_folder(self, repo_id: str, folder: Path) -> None:
        files = {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
        self._commit(repo_id, files)

    def _commit(self, repo_id: str, files: dict[str, bytes]) -> str:
        repo = self.repos.setdefault(repo_id, {})
        repo.update(files)
        digest = hashlib.sha1(repr(sorted((k, hashlib.sha1(v).hexdigest()) for k, v in repo.items())).encode())
        self.commits[repo_id] = digest.hexdigest()
        return self.commits[repo_id]

    def __enter__(self) -> HubServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)


def _handler(hub: HubServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *args: object) -> None:  # quiet
            pass

        def _send(self, code: int, body: bytes = b"", headers: dict[str, str] | None = None,
                  head: bool = False) -> None:
            self.send_response(code)
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            if not head:
                self.wfile.write(body)

        def _json(self, code: int, doc: object) -> None:
            self._send(code, json.dumps(doc).encode(), {"Content-Type": "application/json"})

        def _resolve(self, head: bool) -> None:
            path = unquote(urlparse(self.path).path).lstrip("/")
            hub.requests.append(("HEAD" if head else "GET", "/" + path))
            parts = path.split("/")
            if len(parts) < 5 or parts[2] != "resolve":
                return self._send(404, b"not found", {"X-Error-Code": "EntryNotFound"}, head)
            repo_id, filename = "/".join(parts[:2]), "/".join(parts[4:])
            files = hub.repos.get(repo_id)
            if files is None:
                return self._send(404, b"no repo", {"X-Error-Code": "RepoNotFound"}, head)
            if filename not in files:
                return self._send(404, b"no file", {"X-Error-Code": "EntryNotFound"}, head)
            body = files[filename]
            self._send(200, body, {"X-Repo-Commit": hub.commits[repo_id],
                                   "ETag": f'"{hashlib.sha256(body).hexdigest()}"',
                                   "Content-Type": "application/octet-stream"}, head)

        def do_HEAD(self) -> None:
            self._resolve(head=True)

        def do_GET(self) -> None:
            self._resolve(head=False)

        def do_POST(self) -> None:
            path = unquote(urlparse(self.path).path)
            hub.requests.append(("POST", path))
            body = self.rfile.read(int(self.headers.get("Content-Length") or 0))
            if path == "/api/repos/create":
                doc = json.loads(body)
                repo_id = f"{doc['organization']}/{doc['name']}" if doc.get("organization") else doc["name"]
                hub.repos.setdefault(repo_id, {})
                hub.commits.setdefault(repo_id, "0" * 40)
                return self._json(200, {"url": f"{hub.endpoint}/{repo_id}", "name": repo_id, "id": repo_id})
            if path == "/api/validate-yaml":  # the model card's metadata, checked before an upload
                content = json.loads(body)["content"]
                front = content.split("---")[1] if content.startswith("---") else ""
                try:
                    meta = yaml.safe_load(front)
                except yaml.YAMLError as err:
                    return self._json(400, {"error": f"README.md metadata is not YAML: {err}"})
                if front and not isinstance(meta, dict):
                    return self._json(400, {"error": "README.md metadata is not a mapping"})
                return self._json(200, {"errors": [], "warnings": []})
            parts = path.strip("/").split("/")  # api models owner repo (preupload|commit) revision
            if len(parts) >= 6 and parts[:2] == ["api", "models"] and parts[4] in ("preupload", "commit"):
                repo_id = "/".join(parts[2:4])
                if parts[4] == "preupload":
                    files = json.loads(body)["files"]
                    return self._json(200, {"files": [{"path": f["path"], "uploadMode": "regular", "shouldIgnore": False}
                                                      for f in files]})
                added: dict[str, bytes] = {}
                for line in body.splitlines():
                    item = json.loads(line)
                    if item.get("key") == "file":
                        value = item["value"]
                        if value.get("encoding") != "base64":
                            return self._json(400, {"error": f"file {value.get('path')}: encoding must be base64"})
                        added[value["path"]] = base64.b64decode(value["content"])
                oid = hub._commit(repo_id, added)
                return self._json(200, {"commitUrl": f"{hub.endpoint}/{repo_id}/commit/{oid}", "commitOid": oid,
                                        "pullRequestUrl": None})
            self._json(404, {"error": f"no route for POST {path}"})

    return Handler
