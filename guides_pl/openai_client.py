"""The one client for OpenAI-compatible chat endpoints (vLLM, SGLang, TGI, llama.cpp, Ollama, OpenAI).

Bottom floor (requests/urllib3, numpy; Pillow lazily): the Instructor's VLM labeler and the
Reflector's diagnosis backend both talk through :class:`OpenAIChatClient`.

`POST {base_url}/chat/completions` with `{"model", "messages", "max_tokens", "temperature",
"stream": false}`; images travel inline as `data:image/png;base64,...` URLs. Retries are urllib3's
`Retry` mounted on each thread's requests Session: connection errors, timeouts, 408/409/425/429
and 5xx are retried with exponential backoff plus jitter (`backoff * 2**(n-1)` + uniform
`[0, backoff)`, capped at 30 s); a `Retry-After` header (seconds or an HTTP date) on a 429/503
sets that retry's delay instead (capped at `max_retry_after`); at most `concurrency` requests are
in flight per client.
:meth:`OpenAIChatClient.chat` raises :class:`ChatError` / :class:`ChatUnavailableError` (the
Reflector's diagnosis backend falls back on the latter); :meth:`~OpenAIChatClient.complete`
returns `None` instead (the labeler counts it as unparsed rather than failing a whole dataset).

Credentials: none are sent unless `api_key` or `api_key_env` is given (no `~/.netrc` either), and
the key never appears in logs, reprs or exceptions. Local servers (localhost, 127.0.0.1, ::1) are
reached directly even when `HTTP(S)_PROXY` is set.
"""

from __future__ import annotations

import base64
import io
import logging
import os
import random
import threading
import time
import urllib.parse
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import requests
from requests.adapters import HTTPAdapter
from urllib3.exceptions import MaxRetryError
from urllib3.util.retry import Retry

log = logging.getLogger(__name__)
_RETRY_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504})
_RETRY_AFTER_STATUS = frozenset({429, 503})
_MAX_BACKOFF = 30.0
_LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1")
_NO_PROXY = {"http": None, "https": None}  # request-level None entries override the environment's proxies


class ChatError(RuntimeError):
    """The server answered, but not usefully (non-retryable HTTP status, malformed body)."""


class ChatUnavailableError(ChatError):
    """The server could not be reached (connection refused, timeouts, 429/5xx after the retries)."""


def _no_auth(request: requests.PreparedRequest) -> requests.PreparedRequest:
    # A (truthy) auth hook keeps requests from looking up ~/.netrc credentials for the host.
    return request


def image_data_url(image: np.ndarray) -> str:
    """(H, W, 3) uint8 → `data:image/png;base64,...`."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def to_openai_messages(messages: list[dict[str, Any]], image: np.ndarray | None) -> list[dict[str, Any]]:
    """Replace `{"type": "image"}` placeholders (see `prompt.build_messages`) by image_url parts."""
    out = []
    for m in messages:
        content = m["content"]
        if isinstance(content, str):
            out.append({"role": m["role"], "content": content})
            continue
        parts = []
        for c in content:
            if c.get("type") == "image":
                if image is not None:
                    parts.append({"type": "image_url", "image_url": {"url": image_data_url(image)}})
            else:
                parts.append({"type": "text", "text": c.get("text", "")})
        out.append({"role": m["role"], "content": parts})
    return out


def _retry_after(value: str | None) -> float | None:
    """Seconds to wait from a `Retry-After` header (delta-seconds or an HTTP date); None if absent
    or unreadable."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    from email.utils import parsedate_to_datetime

    try:
        when = parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


class _ChatRetry(Retry):
    """urllib3's `Retry` with this client's rules: the first retry waits `backoff_factor` (urllib3's
    own first retry is immediate), `Retry-After` is read leniently (a float or an HTTP date; an
    unreadable one means "use the backoff") and only on 429/503, capped at `max_retry_after`;
    `on_retry(retry, wait_s, retry_after_s)` is called before each wait (logging, stats)."""

    RETRY_AFTER_STATUS_CODES = _RETRY_AFTER_STATUS
    max_retry_after: float = 60.0
    on_retry: Callable[[Retry, float, float | None], None] | None = None

    def new(self, **kw: Any) -> _ChatRetry:
        out = super().new(**kw)
        out.max_retry_after, out.on_retry = self.max_retry_after, self.on_retry
        return out

    def get_backoff_time(self) -> float:
        n = len(self.history)  # failed tries so far (requests follows redirects itself)
        if n == 0:
            return 0.0
        base = min(self.backoff_factor * 2 ** (n - 1), self.backoff_max)
        return base + random.random() * self.backoff_jitter

    def get_retry_after(self, response: Any) -> float | None:
        if response is None or response.status not in self.RETRY_AFTER_STATUS_CODES:
            return None
        asked = _retry_after(response.headers.get("Retry-After"))
        return None if asked is None else min(asked, self.max_retry_after)

    def sleep(self, response: Any = None) -> None:
        asked = self.get_retry_after(response)
        wait = asked if asked is not None else self.get_backoff_time()
        if self.on_retry is not None:
            self.on_retry(self, wait, asked)
        if wait > 0:
            time.sleep(wait)


class _OwnRetriesFilter(logging.Filter):
    """Drops urllib3's WARNING about a retry of ours: `_on_retry` logs it (at INFO, with the wait),
    so a Reflector whose endpoint is down warns once (its fallback), not once per retry."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args if isinstance(record.args, tuple) else ()
        return not (args and isinstance(args[0], _ChatRetry))


logging.getLogger("urllib3.connectionpool").addFilter(_OwnRetriesFilter())


def _transport_reason(err: requests.RequestException) -> str:
    """What went wrong underneath requests' exception (`ReadTimeoutError`, `NewConnectionError`, ...)."""
    inner = err.args[0] if err.args else None
    if isinstance(inner, MaxRetryError) and inner.reason is not None:
        return type(inner.reason).__name__
    return type(err).__name__


class OpenAIChatClient:
    """Chat completions against an OpenAI-compatible server.

    Args:
        base_url: e.g. "http://127.0.0.1:8000/v1" (`/chat/completions` is appended unless present).
        model: the served model name.
        api_key: bearer token; `api_key_env` names an environment variable to read it from instead.
        concurrency: most requests in flight at once (across threads sharing this client).
        max_retries: retries per request after the first try.
        timeout: seconds per HTTP request.
        backoff: first retry delay in seconds (doubles every retry, capped at 30 s), plus a
            uniform jitter in `[0, backoff)` so clients that failed together do not retry together.
        max_retry_after: longest server-requested `Retry-After` wait honoured, in seconds.
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None = None,
        api_key_env: str | None = None,
        concurrency: int = 8,
        max_retries: int = 3,
        timeout: float = 60.0,
        backoff: float = 0.5,
        max_tokens: int = 128,
        temperature: float = 0.0,
        max_retry_after: float = 60.0,
    ) -> None:
        base = base_url.rstrip("/")
        self.url = base if base.endswith("/chat/completions") else base + "/chat/completions"
        self.model = model
        self._api_key = api_key if api_key else (os.environ.get(api_key_env) if api_key_env else None)
        if api_key_env and not self._api_key:
            raise ValueError(f"environment variable {api_key_env!r} (api_key_env) is not set")
        self.concurrency = max(1, int(concurrency))
        self.max_retries = max(0, int(max_retries))
        self.timeout = timeout
        self.backoff = backoff
        self.max_tokens = max_tokens
        self.temperature = temperature
        self.max_retry_after = float(max_retry_after)
        self.stats = {"requests": 0, "retries": 0, "failures": 0}
        self._lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(self.concurrency)
        self._local = threading.local()  # one requests.Session (keep-alive pool) per thread
        self._proxies = _NO_PROXY if urllib.parse.urlsplit(self.url).hostname in _LOCAL_HOSTS else None

    def _count(self, key: str) -> None:
        with self._lock:
            self.stats[key] += 1

    @property
    def has_api_key(self) -> bool:
        return bool(self._api_key)

    def __repr__(self) -> str:  # never show the key
        auth = "set" if self._api_key else "none"
        return f"OpenAIChatClient(url={self.url!r}, model={self.model!r}, api_key={auth}, concurrency={self.concurrency})"

    def _headers(self) -> dict[str, str]:
        h = {"Content-Type": "application/json"}
        if self._api_key:
            h["Authorization"] = f"Bearer {self._api_key}"
        return h

    def _retry(self) -> _ChatRetry:
        # Built per request from the current settings (callers may change them on a live client).
        retry = _ChatRetry(total=self.max_retries, redirect=False, allowed_methods=None,  # POST too
                           status_forcelist=_RETRY_STATUS, backoff_factor=self.backoff, backoff_max=_MAX_BACKOFF,
                           backoff_jitter=self.backoff, raise_on_status=False, respect_retry_after_header=True)
        retry.max_retry_after, retry.on_retry = self.max_retry_after, self._on_retry
        return retry

    def _on_retry(self, retry: Retry, wait: float, asked: float | None) -> None:
        last = retry.history[-1]
        why = f"HTTP {last.status}" if last.status is not None else type(last.error).__name__
        if asked is not None:
            why += f", Retry-After {asked:g}s"
        self._count("requests")
        self._count("retries")
        log.info("%s: %s, retry %d/%d in %.1fs", self.url, why, len(retry.history), self.max_retries, wait)

    def _post(self, body: dict[str, Any]) -> requests.Response:
        session = getattr(self._local, "session", None)
        if session is None:
            session = self._local.session = requests.Session()
            self._local.adapter = HTTPAdapter()
            session.mount("http://", self._local.adapter)
            session.mount("https://", self._local.adapter)
        self._local.adapter.max_retries = self._retry()  # this thread's adapter: no other request shares it now
        with self._slots:
            return session.post(self.url, json=body, headers=self._headers(), timeout=self.timeout,
                                proxies=self._proxies, auth=_no_auth)

    def chat(self, messages: list[dict[str, Any]], max_tokens: int | None = None) -> str:
        """One chat completion (OpenAI-format messages) -> the answer text.

        Raises:
            ChatUnavailableError: unreachable, or a retryable status, after `max_retries` retries.
            ChatError: a non-retryable HTTP status or a malformed response body.
        """
        body = {"model": self.model, "messages": messages,
                "max_tokens": self.max_tokens if max_tokens is None else int(max_tokens), "temperature": self.temperature,
                "stream": False}  # one JSON body back; some servers stream unless told not to
        # urllib3 retries inside one `_post`; a body cut off mid-read (after the status line) happens
        # past urllib3, so this loop retries that alone, on the same budget and backoff.
        for attempt in range(self.max_retries + 1):
            self._count("requests")
            try:
                r = self._post(body)
            except requests.exceptions.ChunkedEncodingError as err:
                why = type(err).__name__
                if attempt < self.max_retries:
                    wait = min(self.backoff * 2 ** attempt, _MAX_BACKOFF) + random.random() * self.backoff
                    self._count("retries")
                    log.info("%s: %s, retry %d/%d in %.1fs", self.url, why, attempt + 1, self.max_retries, wait)
                    time.sleep(wait)
                    continue
                break
            except (requests.ConnectionError, requests.Timeout) as err:  # urllib3's retries are spent
                why = _transport_reason(err)
                break
            except requests.RequestException as err:  # e.g. an invalid URL: retrying will not help
                self._count("failures")
                raise ChatError(f"{self.url}: {type(err).__name__}: {err}") from None
            if r.status_code == 200:
                return self._content(r)
            why = f"HTTP {r.status_code}"
            if r.status_code not in _RETRY_STATUS:
                self._count("failures")
                raise ChatError(f"{self.url}: {why}: {r.text[:200]}")
            asked = _retry_after(r.headers.get("Retry-After")) if r.status_code in _RETRY_AFTER_STATUS else None
            if asked is not None:
                why += f", Retry-After {asked:g}s"
            break
        self._count("failures")
        raise ChatUnavailableError(f"{self.url}: unreachable after {self.max_retries + 1} tries (last: {why})")

    def _content(self, r: requests.Response) -> str:
        if r.headers.get("Content-Type", "").startswith("text/event-stream"):
            self._count("failures")
            raise ChatError(f"{self.url}: the server streamed its answer (text/event-stream) although the request "
                            f"asked for stream=false")
        try:
            data = r.json()
        except ValueError as err:
            self._count("failures")
            raise ChatError(f"{self.url}: malformed response body (status 200): not JSON ({err}): {r.text[:200]}") from None
        try:
            content = data["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            self._count("failures")
            raise ChatError(f"{self.url}: malformed response body (status 200): no field choices[0].message.content: "
                            f"{r.text[:200]}") from None
        if isinstance(content, list):  # some servers return content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        if content is None:  # e.g. a reasoning model that spent every token thinking
            return ""
        if not isinstance(content, str):
            self._count("failures")
            raise ChatError(f"{self.url}: choices[0].message.content is a {type(content).__name__}, not text")
        return content

    def complete(self, messages: list[dict[str, Any]]) -> str | None:
        """Like :meth:`chat`, but logs the failure and returns None instead of raising."""
        try:
            return self.chat(messages)
        except ChatError as err:
            log.warning("%s", err)
            return None

    def complete_many(
        self, messages: Sequence[list[dict[str, Any]]], images: Sequence[np.ndarray | None] | None = None
    ) -> list[str | None]:
        """Many completions with at most `concurrency` in flight; answers in input order.

        Args:
            messages: prompt messages per query, with `{"type": "image"}` placeholders.
            images: (H, W, 3) uint8 per query (or None), inlined where the placeholder is.
        """
        imgs = list(images) if images is not None else [None] * len(messages)
        payloads = [to_openai_messages(m, im) for m, im in zip(messages, imgs, strict=True)]
        if self.concurrency == 1 or len(payloads) <= 1:
            return [self.complete(p) for p in payloads]
        with ThreadPoolExecutor(max_workers=self.concurrency) as pool:
            return list(pool.map(self.complete, payloads))
