"""Bounded HTTP for every client of this package: a total deadline and a response-size cap.

An HTTP library's timeout bounds each socket read, not a whole request: a server that sends
one byte every 0.4 s never trips a 2 s read timeout, and one that streams without end fills
memory. Two guards, shared by the OpenAI-compatible proposer and the data generator's agents:

- :class:`CappedTransport` wraps the transport the ``openai`` client talks through, and ends a
  response whose body grows past ``max_response_bytes`` (:class:`ResponseTooLarge`), or whose
  body is still arriving at the request's deadline (set per thread with
  :meth:`CappedTransport.deadline`).
- :func:`~medvla_safety.runtime.deadline.call_before` (the kernel's, also the loop's) runs a whole
  call (connect, headers, body, parsing) in a worker thread and gives up at a wall-clock
  deadline (:class:`~medvla_safety.runtime.deadline.DeadlineExceeded`), whatever the call is doing;
  the abandoned call ends by itself at the transport's cap or deadline.

Both clients also share how the ``openai`` client is found (:func:`import_openai`,
:func:`http_module`) and how a server's own reason is read out of an error
(:func:`status_message`).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any, Final

from medvla_safety.errors import MissingDependencyError
from medvla_safety.runtime.deadline import DeadlineExceeded, call_before

__all__ = [
    "DEFAULT_MAX_RESPONSE_BYTES",
    "CappedTransport",
    "DeadlineExceeded",
    "ResponseTooLarge",
    "call_before",
    "cause",
]

DEFAULT_MAX_RESPONSE_BYTES = 4 * 1024 * 1024
"""A chat completion of this project is a few KiB; 4 MiB leaves room for any real answer."""


class ResponseTooLarge(Exception):
    """A response body grew past the cap (the read stops there)."""


def cause(exc: BaseException, kind: type[BaseException]) -> BaseException | None:
    """The first exception of ``kind`` in ``exc``'s chain of causes and contexts."""
    seen: set[int] = set()
    node: BaseException | None = exc
    while node is not None and id(node) not in seen:
        if isinstance(node, kind):
            return node
        seen.add(id(node))
        node = node.__cause__ or node.__context__
    return None


class CappedTransport:
    """An ``httpx``-style transport that caps each response body and ends it at a deadline.

    Args:
        inner: The transport that does the I/O (``HTTPTransport()``, a ``MockTransport``).
        http: The HTTP module (``httpx2`` or ``httpx``) whose types the client uses.
        max_response_bytes: The largest body read; a larger one raises
            :class:`ResponseTooLarge` (wrapped by the client as a connection error).
        clock: Monotonic seconds.
    """

    def __init__(
        self,
        inner: Any,
        http: Any,
        *,
        max_response_bytes: int = DEFAULT_MAX_RESPONSE_BYTES,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if max_response_bytes < 1:
            raise ValueError("max_response_bytes must be at least 1")
        self.inner, self.http = inner, http
        self.max_response_bytes = int(max_response_bytes)
        self._clock = clock
        self._local = threading.local()

    @contextlib.contextmanager
    def deadline(self, at: float) -> Iterator[None]:
        """Requests made by this thread inside the block end at monotonic time ``at``."""
        old = getattr(self._local, "at", None)
        self._local.at = at
        try:
            yield
        finally:
            self._local.at = old

    def handle_request(self, request: Any) -> Any:
        """Send ``request`` through the inner transport; guard the body it answers with."""
        at = getattr(self._local, "at", None)
        response = self.inner.handle_request(request)
        length = response.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > self.max_response_bytes:
            response.close()
            raise ResponseTooLarge(
                f"the response declares {int(length)} bytes, over the cap of "
                f"{self.max_response_bytes}"
            )
        return self.http.Response(
            response.status_code,
            headers=response.headers,
            stream=_capped_type(self.http)(self, response, at),
            extensions=response.extensions,
        )

    def close(self) -> None:
        """Close the inner transport."""
        self.inner.close()


_CAPPED: dict[int, type] = {}


def _capped_type(http: Any) -> type:
    """:class:`_Capped` as a ``SyncByteStream`` of ``http`` (its responses check the type)."""
    key = id(http)
    if key not in _CAPPED:
        _CAPPED[key] = type("CappedStream", (_Capped, http.SyncByteStream), {})
    return _CAPPED[key]


class _Capped:
    """The body of one response, read through the cap and the deadline."""

    def __init__(self, owner: CappedTransport, response: Any, at: float | None) -> None:
        self.owner, self.response, self.at = owner, response, at

    def __iter__(self) -> Iterator[bytes]:
        read = 0
        cap = self.owner.max_response_bytes
        for n, chunk in enumerate(self.response.stream):
            read += len(chunk)
            if read > cap:
                self.response.close()
                raise ResponseTooLarge(f"the response body grew past the cap of {cap} bytes")
            # a body still arriving in pieces past the deadline is dropped (a whole body that
            # came late is the caller's to judge: it is complete, and says how late it is)
            if n and self.at is not None and self.owner._clock() > self.at:
                self.response.close()
                raise DeadlineExceeded("the response body was still arriving at the deadline")
            yield chunk

    def close(self) -> None:
        self.response.close()


# ---- the openai client ------------------------------------------------------------

#: The message fields servers put their reason in (vLLM/OpenAI ``message``, FastAPI
#: ``detail``, ``transformers serve``'s 503 ``error``).
_MESSAGE_KEYS: Final = ("message", "error", "detail", "msg")


def import_openai(purpose: str = "the OpenAI-compatible proposer (openai-v1)") -> Any:
    """The ``openai`` package, or a clear error naming what needs it."""
    try:
        import openai
    except ImportError as exc:
        raise MissingDependencyError(purpose, "openai", exc.name or "openai") from exc
    return openai


def http_module(openai: Any) -> Any:
    """The HTTP library this openai release is built on (httpx2 in 3.x, httpx before)."""
    import importlib

    base = importlib.import_module("openai._base_client")
    for name in ("httpx2", "httpx"):
        module = getattr(base, name, None)
        if module is not None:
            return module
    raise MissingDependencyError("an injected HTTP transport", "openai", "httpx2")


def status_message(exc: Any) -> str:
    """The server's own reason for an error status, whatever shape its body has."""
    text = _reason(getattr(exc, "body", None))  # the SDK unwraps {"error": {...}} already
    if not text:
        response = getattr(exc, "response", None)
        try:
            raw = response.text if response is not None else ""
        except Exception:  # a streamed or closed response
            raw = ""
        text = raw.strip() if isinstance(raw, str) else ""
    if not text:
        text = str(getattr(exc, "message", exc))
    return " ".join(text.split())[:300]


def _reason(body: object, depth: int = 0) -> str:
    """A message found in an error body.

    A string, or the first message field of a mapping (nested ``{"error": {"message": ...}}``,
    FastAPI's ``{"detail": [{"msg": ...}]}``).
    """
    if depth > 3:
        return ""
    if isinstance(body, str):
        return body.strip()
    if isinstance(body, Mapping):
        for key in _MESSAGE_KEYS:
            found = _reason(body.get(key), depth + 1)
            if found:
                loc = body.get("loc")
                if isinstance(loc, list) and loc:
                    return ".".join(str(x) for x in loc) + ": " + found
                return found
        return ""
    if isinstance(body, list) and body:
        parts = [_reason(item, depth + 1) or json.dumps(item, default=str) for item in body[:3]]
        return "; ".join(p for p in parts if p)
    return ""
