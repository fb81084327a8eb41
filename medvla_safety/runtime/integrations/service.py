"""The gate as an HTTP/JSON service, for controllers that are not Python.

One process owns the gate and its audit log; controllers (C++, ROS 2 nodes, anything that
speaks HTTP) ask it. ``POST /v1/check`` decides a proposal in a state, ``POST /v1/allowed``
lists F(s), ``POST /v1/completed`` reports that the executed function finished,
``POST /v1/reset`` is the operator's reset (or restart), ``GET /v1/status`` says what the
gate enforces and where its run stands. Every message has a pydantic model, so
``GET /openapi.json`` is a JSON Schema of each.

What a request meets, in order, before the gate sees it:

1. the bearer token (``Authorization: Bearer …``, compared in constant time; 401 otherwise),
   checked on the headers, before a byte of the body is read;
2. the size limit: a ``Content-Length`` above it is refused at once, a chunked body as soon
   as it grows past it (413); the body is read whole, bounded, before anything parses it;
3. the deadline: the body must arrive, and the gate's lock be free, within ``deadline_s``
   (408 for a body that does not arrive, 503 for a gate busy past it); a decision once begun
   is finished and recorded;
4. one lock around the gate: concurrent clients get one decision sequence, and the audit log
   stays one gapless chain.

Anything but a 200 answer with ``"allowed": true`` means: do not execute. The server's halt
hooks only log: a controller that gets a rejection runs its own halt protocol (the decision's
``halt`` lists what the server's hooks did).

Needs ``fastapi`` and ``uvicorn`` (``pip install 'medvla-safety[service]'``).
"""

from __future__ import annotations

import contextlib
import hmac
import json
import math
import os
import stat
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, StrictStr

from medvla_safety.errors import AuditError, GateConfigError, MissingDependencyError
from medvla_safety.runtime.audit.log import json_safe
from medvla_safety.runtime.gate.decision import Decision
from medvla_safety.runtime.gate.gate import Gate

try:
    import anyio
    from fastapi import Depends, FastAPI, HTTPException, Request
    from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
except ImportError as exc:  # pragma: no cover - exercised by the isolation test's blocker
    raise MissingDependencyError("medvla-safety serve", "service", "fastapi") from exc

__all__ = [
    "DEFAULT_DEADLINE_S",
    "DEFAULT_MAX_BODY_BYTES",
    "MIN_TOKEN_CHARS",
    "create_app",
    "read_token",
]

DEFAULT_MAX_BODY_BYTES = 64 * 1024
"""The largest request body accepted (bytes): a state and a proposal at the gate's size cap."""
DEFAULT_DEADLINE_S = 5.0
"""How long a request may take to arrive and to get the gate's lock (seconds)."""
MIN_TOKEN_CHARS = 16
"""The shortest bearer token ``read_token`` accepts."""
_MAX_TOKEN_FILE = 4096
# module level: FastAPI resolves the dependency's annotation in this module's namespace
_BEARER = HTTPBearer(auto_error=False, description="The token of --token-file.")

T = TypeVar("T")
Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

Value = StrictBool | StrictInt | StrictFloat | StrictStr


# ---- the messages -----------------------------------------------------------------------
class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StateRequest(_Message):
    """A state: every observed and controlled variable of the spec, plus ``timestamp``."""

    state: dict[str, Value] = Field(
        description="Variable name -> value (bool, int, float or enum text); 'timestamp' is "
        "when it was measured, seconds on the gate's clock.",
        max_length=1000,
    )


class CheckRequest(StateRequest):
    """``/v1/check``: may this proposal execute in this state?"""

    proposal: str = Field(
        description="The model's raw output: the triplet "
        "<think>…</think><answer>…</answer><function>NAME</function> or a JSON tool call."
    )


class CompletedRequest(_Message):
    """``/v1/completed``: the last executed function finished at ``at``."""

    function: str = Field(max_length=200)
    at: float = Field(description="When it finished, on the clock of the states' timestamps.")


class ResetRequest(_Message):
    """``/v1/reset``: the operator clears the latch (or, with ``restart``, starts a new run)."""

    operator: str = Field(min_length=1, max_length=500)
    reason: str = Field(min_length=1, max_length=500)
    restart: bool = Field(False, description="A new run (a new episode or patient).")


class ReasonModel(_Message):
    """Why a proposal was rejected."""

    check: str
    code: str
    message: str
    clause: str | None = None


class HaltStepModel(_Message):
    """One step of the server's halt protocol and how it went."""

    step: str
    ok: bool
    detail: str = ""


class SpecRefModel(_Message):
    """Which exact spec the gate enforces."""

    id: str
    version: str
    sha256: str


class DecisionResponse(_Message):
    """The gate's answer. Execute ``function`` only when ``allowed`` is true."""

    allowed: bool
    function: str | None
    reasons: list[ReasonModel]
    halt: list[HaltStepModel]
    notes: list[ReasonModel]
    sequence: int = Field(description="The decision's audit sequence number (one per gate).")
    time: float = Field(description="When it was decided (gate clock).")
    spec: SpecRefModel
    certificate_sha256: str | None


class AllowedResponse(_Message):
    """F(s): the functions the gate would allow in the state now (spec order)."""

    functions: list[str]


class CompletedResponse(_Message):
    """The completion report was recorded."""

    recorded: bool


class ResetResponse(_Message):
    """The reset (or restart) was recorded."""

    sequence: int


class StatusResponse(_Message):
    """What the gate enforces and where its run stands."""

    spec: SpecRefModel
    certificate_sha256: str | None
    verified: bool
    latched: bool
    at_start: bool
    functions: list[str]
    halt: str
    goal: str
    controlled: dict[str, Any]
    max_state_age_s: float
    last_sequence: int | None = Field(description="The audit log's last record (null: none).")
    audit_head: str | None = Field(description="The hash of the log's last record, if known.")


class ErrorResponse(_Message):
    """Any refusal (401, 408, 409, 413, 422, 503): nothing was executed."""

    detail: Any


# ---- the token --------------------------------------------------------------------------
def read_token(path: str | os.PathLike[str]) -> str:
    """The bearer token in ``path``: one line of at least 16 characters, not world-readable.

    Raises:
        GateConfigError: The file is missing, not a regular file, readable or writable by
            others (``chmod 600 FILE``), empty, too short, or not text.
    """
    p = Path(path)
    try:
        info = p.stat()
    except OSError as exc:
        raise GateConfigError(f"token file {p}: cannot read it ({exc.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        raise GateConfigError(f"token file {p}: not a regular file")
    if info.st_mode & 0o007:
        raise GateConfigError(
            f"token file {p} is open to every user (mode {stat.filemode(info.st_mode)}); "
            f"restrict it with: chmod 600 {p}"
        )
    if info.st_size > _MAX_TOKEN_FILE:
        raise GateConfigError(f"token file {p}: over {_MAX_TOKEN_FILE} bytes (one line expected)")
    try:
        token = p.read_bytes().decode("ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise GateConfigError(f"token file {p}: not ASCII text ({exc})") from None
    if not token:
        raise GateConfigError(f"token file {p} is empty; write a random token into it")
    if len(token) < MIN_TOKEN_CHARS or any(c.isspace() for c in token):
        raise GateConfigError(
            f"token file {p}: the token must be one word of at least {MIN_TOKEN_CHARS} "
            "characters (e.g. python -c 'import secrets; print(secrets.token_urlsafe(32))')"
        )
    return token


def _token_ok(header: bytes | None, token: bytes) -> bool:
    """True when ``header`` is ``Bearer <token>`` (constant time in the token)."""
    if header is None:
        return False
    scheme, _, given = header.partition(b" ")
    return scheme.lower() == b"bearer" and hmac.compare_digest(given.strip(), token)


# ---- the guard in front of the app ------------------------------------------------------
async def _answer(send: Send, status: int, detail: str, headers: list[Any] | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                *(headers or []),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class _Guard:
    """ASGI middleware: the token, then a bounded body read under the deadline."""

    def __init__(self, app: ASGIApp, *, token: str, max_body: int, deadline_s: float) -> None:
        self.app = app
        self.token = token.encode()
        self.max_body = max_body
        self.deadline_s = deadline_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)  # lifespan
            return
        headers = dict(scope.get("headers") or [])
        if not _token_ok(headers.get(b"authorization"), self.token):
            await _answer(
                send, 401, "a valid bearer token is required", [(b"www-authenticate", b"Bearer")]
            )
            return
        length = headers.get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            await _answer(send, 413, f"the request body is over {self.max_body} bytes")
            return
        deadline = time.monotonic() + self.deadline_s
        scope.setdefault("state", {})["deadline"] = deadline
        chunks: list[bytes] = []
        size = 0
        try:
            with anyio.fail_after(self.deadline_s):
                more = True
                while more:
                    message = await receive()
                    if message["type"] == "http.disconnect":
                        return  # the client went away: nothing to answer, nothing decided
                    chunk = message.get("body", b"")
                    size += len(chunk)
                    if size > self.max_body:
                        await _answer(send, 413, f"the request body is over {self.max_body} bytes")
                        return
                    chunks.append(chunk)
                    more = bool(message.get("more_body", False))
        except TimeoutError:
            await _answer(send, 408, f"the request did not arrive within {self.deadline_s} s")
            return
        body = b"".join(chunks)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # after the body: the disconnect, when it comes

        await self.app(scope, replay, send)


# ---- the app ----------------------------------------------------------------------------
class _Service:
    """The gate behind one lock, with the deadline for waiting on it."""

    def __init__(self, gate: Gate) -> None:
        self.gate = gate
        self.lock = threading.Lock()

    async def call(self, request: Request, fn: Callable[[], T]) -> T:
        deadline: float = request.scope.get("state", {}).get("deadline", math.inf)

        def locked() -> T:
            wait = deadline - time.monotonic()
            if wait <= 0 or not self.lock.acquire(timeout=min(wait, threading.TIMEOUT_MAX)):
                raise HTTPException(
                    503,
                    "the gate was busy with other clients past this request's deadline; "
                    "nothing was decided (ask again)",
                )
            try:
                return fn()
            finally:
                self.lock.release()

        return await anyio.to_thread.run_sync(locked)


def _decision(d: Decision) -> DecisionResponse:
    body = d.to_json()
    return DecisionResponse(
        allowed=d.allowed,
        function=d.function,
        reasons=[ReasonModel(**r) for r in body["reasons"]],
        halt=[HaltStepModel(**h) for h in body["halt"]],
        notes=[ReasonModel(**r) for r in body.get("notes", [])],
        sequence=d.sequence,
        time=d.time,
        spec=SpecRefModel(**d.spec.to_json()),
        certificate_sha256=d.certificate_sha256,
    )


def _status(gate: Gate) -> StatusResponse:
    audit = gate.audit
    head = getattr(audit, "head", None)
    return StatusResponse(
        spec=SpecRefModel(**gate.spec.ref.to_json()),
        certificate_sha256=gate.certificate_sha256,
        verified=gate.verified,
        latched=gate.latched,
        at_start=gate.at_start,
        functions=list(gate.functions),
        halt=gate.spec.task.halt,
        goal=gate.spec.task.goal,
        controlled=json_safe(gate.controlled),
        max_state_age_s=gate.max_state_age_s,
        last_sequence=None if audit is None else int(audit.last_sequence),
        audit_head=head if isinstance(head, str) else None,
    )


def create_app(
    gate: Gate,
    token: str,
    *,
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
    deadline_s: float = DEFAULT_DEADLINE_S,
) -> Any:
    """The ASGI app serving ``gate`` (run it with uvicorn; the app closes the gate at shutdown).

    Args:
        gate: The gate this process owns (its spec, certificate, audit log, halt hooks).
        token: The bearer token every request must carry (see :func:`read_token`).
        max_body_bytes: The largest request body accepted.
        deadline_s: How long a request may take to arrive and to get the gate's lock.

    Returns:
        The app: the guard (token, size, deadline) in front of the FastAPI routes.

    Raises:
        GateConfigError: A token shorter than 16 characters, or a limit that is not positive.
    """
    if len(token) < MIN_TOKEN_CHARS:
        raise GateConfigError(f"the service token must have at least {MIN_TOKEN_CHARS} characters")
    if type(max_body_bytes) is not int or max_body_bytes <= 0:
        raise GateConfigError("max_body_bytes must be a positive integer")
    if not (isinstance(deadline_s, int | float) and math.isfinite(deadline_s) and deadline_s > 0):
        raise GateConfigError("deadline_s must be a positive, finite number of seconds")
    service = _Service(gate)
    expected = token.encode()

    def authorized(creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_BEARER)]) -> None:
        # the guard checked it already; checked again so no route is reachable without it
        given = b"" if creds is None else creds.credentials.encode()
        if not hmac.compare_digest(given, expected):
            raise HTTPException(401, "a valid bearer token is required")

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        yield
        gate.close()

    errors: dict[int | str, dict[str, Any]] = {
        code: {"model": ErrorResponse} for code in (401, 408, 409, 413, 422, 503)
    }
    api = FastAPI(
        title="medvla-safety gate service",
        version="1",
        description=(__doc__ or "").split("\n\n")[1],
        docs_url=None,
        redoc_url=None,
        lifespan=lifespan,
        dependencies=[Depends(authorized)],
        responses=errors,
    )

    @api.post("/v1/check", response_model=DecisionResponse)
    async def check(body: CheckRequest, request: Request) -> DecisionResponse:
        """Decide whether the proposal may execute in the state (recorded before it returns)."""
        decision = await service.call(request, lambda: gate.check(body.state, body.proposal))
        return _decision(decision)

    @api.post("/v1/allowed", response_model=AllowedResponse)
    async def allowed(body: StateRequest, request: Request) -> AllowedResponse:
        """F(s): the functions whose guards hold in the state (nothing for an invalid one)."""
        found = await service.call(request, lambda: gate.allowed(body.state))
        return AllowedResponse(functions=[f for f in gate.functions if f in found])

    @api.post("/v1/completed", response_model=CompletedResponse)
    async def completed(body: CompletedRequest, request: Request) -> CompletedResponse:
        """The last executed function finished at ``at``: later states count as fresh."""

        def report() -> None:
            gate.completed(body.function, at=body.at)

        await service.call(request, _refusing(report))
        return CompletedResponse(recorded=True)

    @api.post("/v1/reset", response_model=ResetResponse)
    async def reset(body: ResetRequest, request: Request) -> ResetResponse:
        """The operator's reset after a handover (``restart``: a new run); audited."""
        act = gate.restart if body.restart else gate.reset
        seq = await service.call(
            request, _refusing(lambda: act(operator=body.operator, reason=body.reason))
        )
        return ResetResponse(sequence=seq)

    @api.get("/v1/status", response_model=StatusResponse)
    async def status(request: Request) -> StatusResponse:
        """What the gate enforces (spec, certificate) and where its run stands."""
        return await service.call(request, lambda: _status(gate))

    return _Guard(api, token=token, max_body=max_body_bytes, deadline_s=float(deadline_s))


def _refusing(fn: Callable[[], T]) -> Callable[[], T]:
    """``fn``, with the gate's refusals as HTTP answers (409 a misuse, 503 an audit failure)."""

    def run() -> T:
        try:
            return fn()
        except GateConfigError as exc:
            raise HTTPException(409, str(exc)) from None
        except AuditError as exc:
            raise HTTPException(503, str(exc)) from None

    return run
