"""Servers that drip, stream without end or answer garbage: every decision ends on time.

Real HTTP servers on loopback (bounded: each stops by itself), driven by the OpenAI-compatible
proposer and the data generator's agent client exactly as a user's server would be.
"""

from __future__ import annotations

import contextlib
import http.server
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

pytest.importorskip("openai")
pytest.importorskip("httpx2")

Handler = Callable[[http.server.BaseHTTPRequestHandler], None]


def _drip(h: http.server.BaseHTTPRequestHandler) -> None:
    """Headers at once, then one byte of a JSON body every 0.4 s (at most 60 s)."""
    h.send_response(200)
    h.send_header("Content-Type", "application/json")
    h.end_headers()
    for _ in range(150):
        h.wfile.write(b" ")
        h.wfile.flush()
        time.sleep(0.4)


def _drip_headers(h: http.server.BaseHTTPRequestHandler) -> None:
    """The status line, then one byte of a header every 0.4 s (at most 60 s)."""
    h.wfile.write(b"HTTP/1.1 200 OK\r\nX-Slow: ")
    for _ in range(150):
        h.wfile.write(b"a")
        h.wfile.flush()
        time.sleep(0.4)


def _endless(h: http.server.BaseHTTPRequestHandler) -> None:
    """A body that never ends (stops at 2 GB or 60 s, whichever first)."""
    h.send_response(200)
    h.send_header("Content-Type", "application/json")
    h.end_headers()
    chunk = b"[" * 65536
    t0 = time.monotonic()
    for _ in range(32768):
        if time.monotonic() - t0 > 60:
            break
        h.wfile.write(chunk)


def _json(payload: bytes) -> Handler:
    def handle(h: http.server.BaseHTTPRequestHandler) -> None:
        h.send_response(200)
        h.send_header("Content-Type", "application/json")
        h.send_header("Content-Length", str(len(payload)))
        h.end_headers()
        h.wfile.write(payload)

    return handle


@pytest.fixture
def serve() -> Iterator[Callable[[Handler], str]]:
    servers: list[http.server.ThreadingHTTPServer] = []

    def start(handler: Handler) -> str:
        class H(http.server.BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def _any(self) -> None:
                n = int(self.headers.get("Content-Length") or 0)
                self.rfile.read(n)
                with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                    handler(self)  # a client that gives up is what the test wants

            do_GET = do_POST = _any

        srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), H)
        srv.daemon_threads = True
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        servers.append(srv)
        return f"http://127.0.0.1:{srv.server_address[1]}/v1"

    yield start
    for srv in servers:
        srv.shutdown()
        srv.server_close()


def _propose(base_url: str, make_obs: Any, states: Any, **kw: Any) -> tuple[Any, float]:
    from medvla_policy.openai_compat import OpenAICompatibleProposer

    p = OpenAICompatibleProposer(
        model="m", base_url=base_url, timeout_s=2.0, check_images=False, mode="text", **kw
    )
    t0 = time.monotonic()
    try:
        r = p.propose(make_obs(states["aligned"]))
    finally:
        p.close()
    return r, time.monotonic() - t0


@pytest.mark.parametrize("handler", [_drip, _drip_headers], ids=["body", "headers"])
def test_a_drip_feeding_server_is_cut_at_the_decisions_deadline(
    serve: Any, make_obs: Any, states: Any, handler: Handler
) -> None:
    r, took = _propose(serve(handler), make_obs, states, max_retries=3)
    assert r.function is None and r.error is not None
    assert "2.00 s" in r.error or "deadline" in r.error, r.error
    assert took < 3.5  # the 2 s deadline, not 0.4 s per byte for a minute


def test_an_endless_server_is_cut_at_the_size_cap(serve: Any, make_obs: Any, states: Any) -> None:
    r, took = _propose(serve(_endless), make_obs, states, max_response_bytes=1 << 20)
    assert r.function is None and r.error is not None
    assert "cap of 1048576 bytes" in r.error, r.error
    assert took < 3.5


def test_a_declared_oversized_body_is_refused_unread(
    serve: Any, make_obs: Any, states: Any
) -> None:
    r, _ = _propose(serve(_json(b"{}" * 5000)), make_obs, states, max_response_bytes=1000)
    assert r.error is not None and "declares 10000 bytes, over the cap of 1000" in r.error


@pytest.mark.parametrize(
    "payload",
    [b"[" * 200_000 + b"]" * 200_000, b'{"object": "list", "data": [{"id": "\xff\xfe"}]}'],
    ids=["nested", "bad-utf8"],
)
def test_the_agent_client_turns_garbage_into_a_clear_error(serve: Any, payload: bytes) -> None:
    from medvla_policy.data.errors import DatagenError
    from medvla_policy.data.llm import AgentServer, ChatClient

    client = ChatClient(AgentServer(serve(_json(payload)), "m", timeout_s=2.0, max_retries=0))
    try:
        with pytest.raises(DatagenError, match="unusable answer"):
            client.check()
        with pytest.raises(DatagenError, match="unusable answer"):
            client.complete([{"role": "user", "content": "hi"}])
    finally:
        client.close()


def test_the_agent_client_ends_a_dripping_request_on_time(serve: Any) -> None:
    from medvla_policy.data.errors import DatagenError
    from medvla_policy.data.llm import AgentServer, ChatClient

    client = ChatClient(AgentServer(serve(_drip), "m", timeout_s=1.0, max_retries=1))
    t0 = time.monotonic()
    try:
        with pytest.raises(DatagenError, match="did not finish within"):
            client.check()
    finally:
        client.close()
    assert time.monotonic() - t0 < 4.0  # two tries of 1 s and a pause, not a minute


def test_the_cli_exits_with_a_clear_error_on_a_garbage_agent_server(
    serve: Any, tmp_path: Any
) -> None:
    from typer.testing import CliRunner

    from medvla_safety.outputs.cli import app

    url = serve(_json(b"[" * 200_000 + b"]" * 200_000))
    out = tmp_path / "set"
    r = CliRunner().invoke(
        app,
        ["datagen", "--out", str(out), "--agent-server", url, "--agent-model", "m"],
    )
    assert r.exit_code == 1, r.output  # a run that failed, with its reason, not a traceback
    assert not isinstance(r.exception, RecursionError | UnicodeDecodeError)
    assert "unusable answer" in " ".join(r.output.split())
    assert not out.exists() or not any(out.iterdir())  # nothing half-done
