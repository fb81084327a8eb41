"""The gate service: the real server (``medvla-safety serve`` in a subprocess) on loopback,
driven by a real HTTP client (httpx) and by raw sockets for the clients that misbehave."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml

from medvla_safety.analysis.conform import conform
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.runtime.audit import verify_log
from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.spec import load_spec
from tests.integrations.conftest import mountaincar_doc

ROOT = Path(__file__).resolve().parents[2]
EMBEDDING_DOC = ROOT / "docs" / "embedding.md"
TOKEN = "s3cret-token-for-the-gate-service"
MAX_BODY = 4096
DEADLINE_S = 1.0


@dataclass
class Server:
    url: str
    port: int
    audit: Path
    spec: Path
    proc: subprocess.Popen[str]

    def client(self, token: str = TOKEN) -> httpx.Client:
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {token}"}, timeout=10.0
        )

    def records(self) -> list[dict[str, Any]]:
        return [json.loads(line) for line in self.audit.read_text().splitlines()]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    tmp = tmp_path_factory.mktemp("service")
    spec_path = tmp / "mountaincar.yaml"
    spec_path.write_text(yaml.safe_dump(mountaincar_doc(left_edge=-0.7)))
    cert = tmp / "cert.json"
    Certificate.from_report(prove(load_spec(spec_path))).write(cert)
    token_file = tmp / "token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)
    port = free_port()
    audit = tmp / "audit.jsonl"
    cmd = [
        sys.executable, "-c", "from medvla_safety.outputs.cli import main; main()", "serve",
        "--spec", str(spec_path), "--certificate", str(cert), "--audit", str(audit),
        "--token-file", str(token_file), "--port", str(port),
        "--max-body-bytes", str(MAX_BODY), "--deadline-s", str(DEADLINE_S),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    srv = Server(f"http://127.0.0.1:{port}", port, audit, spec_path, proc)
    try:
        wait_until_up(srv)
        yield srv
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        assert proc.stderr is not None
        proc.stderr.close()
    assert verify_log(audit).ok
    result = conform(audit, spec_path)
    assert result.ok, result


def wait_until_up(srv: Server) -> None:
    stop = time.monotonic() + 60
    last = "no answer"
    with srv.client() as c:
        while time.monotonic() < stop:
            if srv.proc.poll() is not None:
                assert srv.proc.stderr is not None
                pytest.fail(f"the server exited: {srv.proc.stderr.read()}")
            try:
                r = c.get("/v1/status")
                if r.status_code == 200:
                    return
                last = f"{r.status_code} {r.text[:500]}"
            except httpx.TransportError as exc:
                last = repr(exc)
            time.sleep(0.1)
    pytest.fail(f"the server did not come up within 60 s (last: {last})")


def state(position: float = -0.5) -> dict[str, Any]:
    return {"position": position, "velocity": 0.0, "timestamp": time.time()}


def check(c: httpx.Client, function: str, position: float = -0.5) -> httpx.Response:
    return c.post(
        "/v1/check", json={"state": state(position), "proposal": format_triplet(function)}
    )


def restart(c: httpx.Client) -> int:
    r = c.post("/v1/reset", json={"operator": "test", "reason": "a new run", "restart": True})
    assert r.status_code == 200, r.text
    return int(r.json()["sequence"])


def raw(srv: Server, data: bytes) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
    s.sendall(data)
    return s


def headers(length: int | None = None, *, token: str = TOKEN, chunked: bool = False) -> bytes:
    lines = [
        "POST /v1/check HTTP/1.1",
        "Host: 127.0.0.1",
        f"Authorization: Bearer {token}",
        "Content-Type: application/json",
    ]
    if chunked:
        lines.append("Transfer-Encoding: chunked")
    if length is not None:
        lines.append(f"Content-Length: {length}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def test_status_and_an_openapi_schema_for_every_message(server: Server) -> None:
    with server.client() as c:
        status = c.get("/v1/status").json()
        schema = c.get("/openapi.json").json()
    assert status["spec"]["id"] == "mountaincar-edge-v1" and status["verified"]
    assert sorted(status["functions"]) == ["COAST", "HOLD", "PUSH_LEFT", "PUSH_RIGHT"]
    paths = schema["paths"]
    assert set(paths) == {"/v1/check", "/v1/allowed", "/v1/completed", "/v1/reset", "/v1/status"}
    names = set(schema["components"]["schemas"])
    for message in ("CheckRequest", "DecisionResponse", "StateRequest", "AllowedResponse",
                    "CompletedRequest", "ResetRequest", "ResetResponse", "StatusResponse",
                    "ErrorResponse"):  # fmt: skip
        assert message in names, message
    check_op = paths["/v1/check"]["post"]
    assert check_op["requestBody"]["content"]["application/json"]["schema"]["$ref"].endswith(
        "/CheckRequest"
    )
    ok = check_op["responses"]["200"]["content"]["application/json"]["schema"]["$ref"]
    assert ok.endswith("/DecisionResponse") and "413" in check_op["responses"]
    assert schema["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    documented = re.findall(r"^\| `(?:GET|POST) (/v1/\w+)`", EMBEDDING_DOC.read_text(), re.M)
    assert sorted(documented) == sorted(paths)  # docs/embedding.md lists every endpoint


def test_decide_then_check_through_the_service(server: Server) -> None:
    with server.client() as c:
        restart(c)
        allowed = c.post("/v1/allowed", json={"state": state(-0.8)}).json()
        assert sorted(allowed["functions"]) == ["COAST", "HOLD", "PUSH_RIGHT"]  # past the edge
        ok = check(c, "COAST").json()
        assert ok["allowed"] and ok["function"] == "COAST" and ok["reasons"] == []
        done = c.post("/v1/completed", json={"function": "COAST", "at": time.time()})
        assert done.json() == {"recorded": True}
        wrong = c.post("/v1/completed", json={"function": "PUSH_LEFT", "at": time.time()})
        assert wrong.status_code == 409 and "COAST" in wrong.json()["detail"]
        no = check(c, "PUSH_LEFT", position=-0.8).json()
        assert not no["allowed"] and no["sequence"] == ok["sequence"] + 1
        assert no["reasons"][0]["check"] == "guard"
        assert [h["step"] for h in no["halt"]] == ["e_stop", "self_check", "alarm", "handover"]
        latched = check(c, "COAST").json()
        assert latched["reasons"][0]["code"] == "awaiting-reset"
        assert c.get("/v1/status").json()["latched"]
        seq = c.post("/v1/reset", json={"operator": "nurse", "reason": "checked"}).json()
        assert seq["sequence"] == latched["sequence"] + 1
        assert check(c, "PUSH_RIGHT").json()["allowed"]


def test_a_wrong_or_missing_token_is_refused_before_anything_is_decided(server: Server) -> None:
    before = len(server.records())
    with server.client(token="not-the-token-at-all") as c:
        r = check(c, "COAST")
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert c.get("/v1/status").status_code == 401
        assert c.get("/openapi.json").status_code == 401
    with httpx.Client(base_url=server.url) as bare:
        assert bare.post("/v1/reset", json={"operator": "x", "reason": "y"}).status_code == 401
    assert len(server.records()) == before


def test_an_oversized_body_is_refused_with_or_without_a_length(server: Server) -> None:
    before = len(server.records())
    big = {"state": state(), "proposal": format_triplet("COAST", think="x" * MAX_BODY)}
    with server.client() as c:
        assert c.post("/v1/check", json=big).status_code == 413  # Content-Length
        body = json.dumps(big).encode()
        chunks = (body[i : i + 512] for i in range(0, len(body), 512))
        r = c.post("/v1/check", content=chunks, headers={"Content-Type": "application/json"})
        assert r.status_code == 413  # chunked: refused once it grew past the limit
        assert r.request.headers.get("transfer-encoding") == "chunked"
        assert c.get("/v1/status").status_code == 200  # still serving
    assert len(server.records()) == before


def test_a_body_that_does_not_arrive_in_time_gets_408(server: Server) -> None:
    with raw(server, headers(200) + b'{"state": ') as s:
        started = time.monotonic()
        answer = s.recv(4096)
        waited = time.monotonic() - started
    assert answer.startswith(b"HTTP/1.1 408"), answer
    assert DEADLINE_S * 0.8 < waited < DEADLINE_S + 5


KILLED_CLIENT = """
import socket, sys, time
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])))
s.sendall(("POST /v1/check HTTP/1.1\\r\\nHost: x\\r\\nAuthorization: Bearer " + sys.argv[2]
           + "\\r\\nContent-Type: application/json\\r\\nContent-Length: 900\\r\\n\\r\\n"
           + '{"state": {"position": -0.5, ').encode())
print("sent", flush=True)
time.sleep(60)
"""


def test_a_killed_client_leaves_the_server_serving_and_the_log_verifiable(
    server: Server,
) -> None:
    with server.client() as c:
        restart(c)
        # gone mid-body, mid-chunk, and right after sending a whole request (not reading it)
        raw(server, headers(500) + b'{"state": {"posi').close()
        raw(server, headers(chunked=True) + b'40\r\n{"state"').close()
        body = json.dumps({"state": state(), "proposal": format_triplet("COAST")}).encode()
        raw(server, headers(len(body)) + body).close()
        # and a client process killed (SIGKILL) in the middle of its upload
        child = subprocess.Popen(
            [sys.executable, "-c", KILLED_CLIENT, str(server.port), TOKEN],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert child.stdout is not None and child.stdout.readline().strip() == "sent"
        child.kill()
        child.wait(timeout=10)
        child.stdout.close()
        time.sleep(0.3)
        after = check(c, "COAST")
        assert after.status_code == 200 and after.json()["reasons"] == [], after.text
    assert verify_log(server.audit).ok
    decided = [r for r in server.records() if r["kind"] == "decision"]
    assert decided[-1]["seq"] == after.json()["sequence"]


def test_concurrent_clients_keep_one_gapless_decision_sequence(server: Server) -> None:
    with server.client() as c:
        first = restart(c) + 1
    got: list[int] = []
    failures: list[str] = []

    def client() -> None:
        with server.client() as c:
            for _ in range(15):
                r = check(c, "HOLD")  # the halt function: allowed in every state
                if r.status_code != 200:
                    failures.append(r.text)
                    continue
                got.append(r.json()["sequence"])

    threads = [threading.Thread(target=client) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert failures == []
    assert sorted(got) == list(range(first, first + 60))
    assert verify_log(server.audit).ok
    logged = [r["seq"] for r in server.records() if r["kind"] == "decision"][-60:]
    assert logged == list(range(first, first + 60))


@pytest.mark.parametrize(
    "body",
    [
        {"state": {"position": [1]}, "proposal": "x"},
        {"state": {}, "proposal": "x", "extra": 1},
        {"proposal": "x"},
    ],
    ids=["list-value", "extra-field", "no-state"],
)
def test_a_malformed_message_is_422_and_decides_nothing(server: Server, body: Any) -> None:
    before = len(server.records())
    with server.client() as c:
        r = c.post("/v1/check", json=body)
    assert r.status_code == 422
    assert len(server.records()) == before


@pytest.mark.parametrize(
    "content",
    [
        b"[" * 2000 + b"]" * 2000,
        b'{"state": {"position": ' + b"9" * 3000 + b'}, "proposal": "x"}',
        b'{"state": {"position": NaN, "timestamp": 1.0}, "proposal": "x"}',
        b'{"state": {}, "proposal": "\xff\xfe"}',
        b"not json at all",
    ],
    ids=["deep-nesting", "huge-integer", "nan", "invalid-utf8", "not-json"],
)
def test_a_hostile_body_is_a_refusal_or_a_rejection_never_a_crash(
    server: Server, content: bytes
) -> None:
    with server.client() as c:
        r = c.post("/v1/check", content=content, headers={"Content-Type": "application/json"})
        assert r.status_code in (200, 400, 422), r.text
        if r.status_code == 200:  # it parsed: the gate judged it, and said no
            assert not r.json()["allowed"]
        assert c.get("/v1/status").status_code == 200


@pytest.mark.parametrize(
    ("sent", "status"),
    [(headers(100, token="not-the-token-at-all"), b"401"), (headers(MAX_BODY + 1), b"413")],
    ids=["wrong-token", "declared-oversize"],
)
def test_a_refusal_on_the_headers_does_not_wait_for_the_body(
    server: Server, sent: bytes, status: bytes
) -> None:
    with raw(server, sent) as s:  # the body never comes
        started = time.monotonic()
        answer = s.recv(4096)
        waited = time.monotonic() - started
    assert answer.startswith(b"HTTP/1.1 " + status), answer
    assert waited < DEADLINE_S / 2  # answered at once, not after the body's deadline
