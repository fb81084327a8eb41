"""A vision-language model behind an OpenAI-compatible server (``openai-v1``).

Talks to vLLM, SGLang, Ollama, llama.cpp's server (or OpenAI) through the ``openai`` client:
the state-aware prompt of :mod:`policy.prompt`, both camera views as PNG data URLs, and one of
these ways of asking for the decision (``mode``):

* ``"tools"``: one tool per admitted function (no parameters), ``tool_choice="required"``;
* ``"tool-enum"``: one tool ``propose_function`` whose ``function`` argument is an enum of the
  admitted names (with bounded ``think``/``answer``), forced by name;
* ``"json-schema"``: structured output, ``response_format`` with the same schema;
* ``"text"``: the plain triplet;
* ``"auto"`` (default): ``tool-enum``, then ``json-schema``, then ``text``, moving on when the
  server says it does not support a feature (HTTP 400/422/501), and remembering what worked.

The admitted names follow ``constraint`` as in :mod:`policy.grammar`: F(s_t) for ``state``,
every function for ``syntax`` and ``off``. The server may still answer anything; the kernel
parser and the gate decide.

Fail closed: a timeout, a connection failure, retries exhausted, a server error, a malformed
answer or a stale one (an answer that arrives after a newer observation was posed, a replayed
completion id, or an observation older than one already seen) is a reply with ``error`` set.
Retries are bounded and share one deadline per decision (``timeout_s``).

Example:
    >>> p = OpenAICompatibleProposer(model="qwen2.5-vl-3b",
    ...                              base_url="http://localhost:8000/v1")  # doctest: +SKIP
    >>> p.propose(observation).function  # doctest: +SKIP
    'ALIGN_NEEDLE'
"""

from __future__ import annotations

import collections
import json
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Final, Literal

from medvla_safety.errors import MissingDependencyError
from medvla_safety.loop import ProposerInput, ProposerReply
from medvla_safety.spec import Spec, load_spec
from policy.errors import ProposerOptionError
from policy.grammar import ConstraintMode, TripletBounds, constrained_functions
from policy.images import FrameError, to_data_url
from policy.prompt import (
    PROMPT_VERSION,
    build_prompt,
    openai_messages,
    present_frames,
    spec_for,
)

__all__ = ["MODES", "TOOL_NAME", "OpenAICompatibleProposer"]

Mode = Literal["auto", "tools", "tool-enum", "json-schema", "text"]

#: The ways of asking, in the order ``auto`` tries them.
MODES: Final[tuple[str, ...]] = ("tool-enum", "json-schema", "text", "tools")
_AUTO_ORDER: Final = ("tool-enum", "json-schema", "text")
#: The single tool of ``tool-enum`` mode.
TOOL_NAME: Final = "propose_function"
_UNSUPPORTED_STATUS: Final = frozenset({400, 422, 501})
_RETRY_STATUS: Final = frozenset({408, 409, 429, 500, 502, 503, 504})


class _Unsupported(Exception):
    """The server rejected a feature of the request (move on in ``auto`` mode)."""


class _Failed(Exception):
    """No usable answer (timeout, retries exhausted, server error)."""


def _import_openai() -> Any:
    try:
        import openai
    except ImportError as exc:
        raise MissingDependencyError(
            "the OpenAI-compatible proposer (openai-v1)", "openai", exc.name or "openai"
        ) from exc
    return openai


def _schema(names: Sequence[str], bounds: TripletBounds) -> dict[str, Any]:
    return {
        "type": "object",
        "properties": {
            "think": {"type": "string", "maxLength": bounds.think_max_chars},
            "answer": {"type": "string", "maxLength": bounds.answer_max_chars},
            "function": {"type": "string", "enum": list(names)},
        },
        "required": ["think", "answer", "function"],
        "additionalProperties": False,
    }


class OpenAICompatibleProposer:
    """Proposes with a model served behind an OpenAI-compatible chat completions API.

    Args:
        model: The served model name.
        base_url: The server's ``/v1`` URL.
        api_key: The key (local servers accept any; default ``"EMPTY"``).
        mode: ``"auto"``, ``"tools"``, ``"tool-enum"``, ``"json-schema"`` or ``"text"``.
        constraint: ``"off"``, ``"syntax"`` or ``"state"``: which names the tools/enum admit.
        timeout_s: Deadline of one decision, retries included.
        max_retries: Retries after a timeout, connection failure, 408/409/429 or 5xx.
        retry_backoff_s: First pause between attempts (doubles each retry, capped by the
            deadline).
        temperature: Sampling temperature (0 = greedy where the server honours it).
        max_tokens: Completion token budget (default: enough for the bounded triplet).
        seed: Sent to servers that support seeded sampling (None to omit).
        think_max_chars: Bound on the reasoning (prompt and schema).
        answer_max_chars: Bound on the judgement (prompt and schema).
        max_clock_skew_s: When set, an answer whose ``created`` time is older than the request
            by more than this is stale.
        extra_body: Extra JSON fields for server-specific options.
        spec: Spec used for the prompt's descriptions (default: the observation's spec).
        client: An ``openai.OpenAI`` client to use as is.
        http_client: An HTTP client for the openai client to use (``httpx2.Client`` with
            openai 3.x, ``httpx.Client`` before), e.g. for proxies.
        transport: A transport of that HTTP library (e.g. ``httpx2.MockTransport``) for a new
            client; how the tests serve recorded responses without a network.
        sleep: Pauses between retries (injected in tests).
        clock: Monotonic seconds (injected in tests).
        wall_clock: Epoch seconds, for ``max_clock_skew_s`` (injected in tests).
    """

    id = "openai-v1"

    def __init__(
        self,
        *,
        model: str,
        base_url: str = "http://localhost:8000/v1",
        api_key: str | None = None,
        mode: Mode = "auto",
        constraint: str = "state",
        timeout_s: float = 30.0,
        max_retries: int = 2,
        retry_backoff_s: float = 0.5,
        temperature: float = 0.0,
        max_tokens: int | None = None,
        seed: int | None = 0,
        think_max_chars: int = TripletBounds.think_max_chars,
        answer_max_chars: int = TripletBounds.answer_max_chars,
        max_clock_skew_s: float | None = None,
        extra_body: Mapping[str, Any] | None = None,
        spec: Spec | str | None = None,
        client: Any = None,
        http_client: Any = None,
        transport: Any = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        openai = _import_openai()
        self._openai = openai
        if mode not in ("auto", *MODES):
            raise ProposerOptionError(self.id, "mode", f"use one of auto, {', '.join(MODES)}")
        try:
            self.constraint = ConstraintMode.parse(constraint)
            self.bounds = TripletBounds(think_max_chars, answer_max_chars)
        except ValueError as exc:
            raise ProposerOptionError(self.id, "constraint/bounds", str(exc)) from None
        if not timeout_s > 0:
            raise ProposerOptionError(self.id, "timeout_s", "must be positive")
        if max_retries < 0:
            raise ProposerOptionError(self.id, "max_retries", "must not be negative")
        if sum(x is not None for x in (client, http_client, transport)) > 1:
            raise ProposerOptionError(
                self.id, "client", "pass one of client, http_client, transport"
            )
        self.model = model
        self.mode: Mode = mode
        self.active_mode: str | None = None if mode == "auto" else mode
        self._timeout_s = float(timeout_s)
        self._max_retries = int(max_retries)
        self._backoff = float(retry_backoff_s)
        self._temperature = float(temperature)
        self._max_tokens = max_tokens
        self._seed = seed
        self._skew = max_clock_skew_s
        self._extra_body = dict(extra_body or {})
        self._spec = load_spec(spec) if spec is not None else None
        self._sleep, self._clock, self._wall = sleep, clock, wall_clock
        self._owns_client = client is None
        if client is None:
            if transport is not None:
                http_client = _http_module(openai).Client(transport=transport)
            client = openai.OpenAI(
                api_key=api_key or "EMPTY",
                base_url=base_url,
                timeout=self._timeout_s,
                max_retries=0,
                http_client=http_client,
            )
        self._client = client
        self._lock = threading.Lock()
        self._newest = -1
        self._seen: collections.deque[str] = collections.deque(maxlen=4096)
        self._closed = False

    # ---- request -------------------------------------------------------------------
    def _names(self, observation: ProposerInput) -> tuple[str, ...]:
        names = constrained_functions(self.constraint, observation)
        return tuple(observation.functions) if names is None else names

    def _request(
        self, mode: str, messages: list[dict[str, Any]], names: Sequence[str], spec: Spec | None
    ) -> dict[str, Any]:
        budget = self._max_tokens or (
            self.bounds.think_max_chars + self.bounds.answer_max_chars + 128
        )
        req: dict[str, Any] = {
            "model": self.model,
            "messages": messages,
            "temperature": self._temperature,
            "max_tokens": budget,
        }
        if self._seed is not None:
            req["seed"] = self._seed
        if mode == "tools":
            tools = []
            for name in names:
                action = spec.functions.get(name) if spec is not None else None
                fn: dict[str, Any] = {
                    "name": name,
                    "parameters": {
                        "type": "object",
                        "properties": {},
                        "additionalProperties": False,
                    },
                }
                if action is not None and action.description:
                    fn["description"] = action.description
                tools.append({"type": "function", "function": fn})
            req["tools"] = tools
            req["tool_choice"] = "required"
        elif mode == "tool-enum":
            req["tools"] = [
                {
                    "type": "function",
                    "function": {
                        "name": TOOL_NAME,
                        "description": "Propose the next function to execute, with your reasoning.",
                        "parameters": _schema(names, self.bounds),
                    },
                }
            ]
            req["tool_choice"] = {"type": "function", "function": {"name": TOOL_NAME}}
        elif mode == "json-schema":
            req["response_format"] = {
                "type": "json_schema",
                "json_schema": {
                    "name": "proposal",
                    "strict": True,
                    "schema": _schema(names, self.bounds),
                },
            }
        if self._extra_body:
            req["extra_body"] = dict(self._extra_body)
        return req

    def _call(self, req: dict[str, Any], deadline: float) -> tuple[Any, int]:
        openai = self._openai
        last = "no attempt was made"
        attempts = 0
        for attempt in range(self._max_retries + 1):
            remaining = deadline - self._clock()
            if remaining <= 0:
                raise _Failed(f"timed out after {attempts} attempt(s); last error: {last}")
            attempts += 1
            try:
                client = self._client.with_options(timeout=remaining, max_retries=0)
                return client.chat.completions.create(**req), attempts
            except openai.APIStatusError as exc:
                status = int(exc.status_code)
                last = f"HTTP {status}: {_status_message(exc)}"
                if status in _UNSUPPORTED_STATUS:
                    raise _Unsupported(last) from exc
                if status not in _RETRY_STATUS:
                    raise _Failed(f"server refused the request ({last})") from exc
            except openai.APITimeoutError:
                last = "request timed out"
            except openai.APIConnectionError as exc:
                last = f"connection failed: {exc}"
            except openai.OpenAIError as exc:  # malformed bodies and other client errors
                raise _Failed(f"unusable response: {type(exc).__name__}: {exc}") from exc
            if attempt < self._max_retries:
                pause = min(self._backoff * 2**attempt, max(0.0, deadline - self._clock()))
                if pause > 0:
                    self._sleep(pause)
        raise _Failed(f"no answer after {attempts} attempt(s); last error: {last}")

    # ---- response ------------------------------------------------------------------
    def _raw(self, mode: str, response: Any) -> tuple[str, str | None, dict[str, object]]:
        meta: dict[str, object] = {}
        choices = getattr(response, "choices", None)
        if not isinstance(choices, list):
            kind = type(response).__name__
            return "", f"the server's answer is not a chat completion ({kind})", meta
        if not choices:
            return "", "the server returned no choices", meta
        choice = choices[0]
        meta["finish_reason"] = choice.finish_reason
        message = choice.message
        content = message.content if isinstance(message.content, str) else ""
        calls = list(message.tool_calls or [])
        if content and calls:
            meta["content"] = content[:2000]
        if mode in ("tools", "tool-enum") and calls:
            dumped = [_dump_call(c) for c in calls]
            if len(calls) != 1:
                raw = json.dumps(dumped, ensure_ascii=False)
                return (
                    raw,
                    f"the server returned {len(calls)} tool calls; exactly one is required",
                    meta,
                )
            call = dumped[0]
            fn = call.get("function")
            name, args = (
                (fn.get("name"), fn.get("arguments")) if isinstance(fn, dict) else (None, None)
            )
            if mode == "tool-enum":
                if name != TOOL_NAME:
                    raw = json.dumps(call, ensure_ascii=False)
                    return raw, f"the server called tool {name!r}, not {TOOL_NAME!r}", meta
                if isinstance(args, str):
                    return args, None, meta
                return json.dumps(args, ensure_ascii=False), None, meta
            return (
                json.dumps(
                    {"type": "function", "function": {"name": name, "arguments": args}},
                    ensure_ascii=False,
                ),
                None,
                meta,
            )
        if mode in ("tools", "tool-enum"):
            meta["fell_back_to_content"] = True
        return content, None, meta

    def _stale(self, observation: ProposerInput, response: Any, sent_wall: float) -> str | None:
        with self._lock:
            if self._newest > observation.observation_id:
                return (
                    f"stale answer: observation {self._newest} was posed while waiting for "
                    f"observation {observation.observation_id}"
                )
            rid = getattr(response, "id", None)
            if isinstance(rid, str) and rid:
                if rid in self._seen:
                    return f"stale answer: completion id {rid!r} was already used"
                self._seen.append(rid)
        created = getattr(response, "created", None)
        skew = self._skew
        if skew is not None and isinstance(created, int | float) and created < sent_wall - skew:
            return (
                f"stale answer: created at {created:.0f}, {sent_wall - created:.0f} s "
                "before the request"
            )
        return None

    # ---- protocol ------------------------------------------------------------------
    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Ask the server about one observation (every failure is a reply with an error)."""
        meta: dict[str, object] = {
            "proposer": self.id,
            "model": self.model,
            "prompt_version": PROMPT_VERSION,
            "constraint": self.constraint.value,
        }
        if self._closed:
            return ProposerReply.from_raw("", observation, error="proposer is closed", meta=meta)
        with self._lock:
            if observation.observation_id < self._newest:
                err = (
                    f"stale observation {observation.observation_id}: observation "
                    f"{self._newest} was already posed"
                )
                return ProposerReply.from_raw("", observation, error=err, meta=meta)
            self._newest = observation.observation_id
        t0 = self._clock()
        deadline = t0 + self._timeout_s
        names = self._names(observation)
        meta["offered"] = list(names)
        if not names:
            return ProposerReply.from_raw(
                "", observation, meta=meta, error="F(s_t) is empty: nothing may be proposed"
            )
        spec = self._spec
        try:
            prompt = build_prompt(observation, spec=spec, bounds=self.bounds)
            urls = [to_data_url(f, i) for i, f in enumerate(present_frames(observation))]
        except FrameError as exc:
            return ProposerReply.from_raw("", observation, error=f"bad frame: {exc}", meta=meta)
        meta["prompt_sha256"] = prompt.sha256
        messages = openai_messages(prompt, urls)
        spec = spec_for(observation, spec)
        modes = [self.active_mode] if self.active_mode else list(_AUTO_ORDER)
        attempts = 0
        notes: list[str] = []
        for mode in modes:
            assert mode is not None
            sent_wall = self._wall()
            try:
                response, n = self._call(self._request(mode, messages, names, spec), deadline)
            except _Unsupported as exc:
                notes.append(f"{mode}: {exc}")
                attempts += 1
                continue
            except _Failed as exc:
                meta.update(mode=mode, latency_s=self._clock() - t0, unsupported=notes)
                return ProposerReply.from_raw("", observation, error=str(exc), meta=meta)
            except Exception as exc:  # a broken client must not take the loop down
                meta.update(mode=mode, latency_s=self._clock() - t0)
                err = f"request failed: {type(exc).__name__}: {exc}"
                return ProposerReply.from_raw("", observation, error=err, meta=meta)
            attempts += n
            elapsed = self._clock() - t0
            meta.update(
                mode=mode,
                attempts=attempts,
                latency_s=elapsed,
                response_id=getattr(response, "id", None),
            )
            usage = getattr(response, "usage", None)
            if usage is not None:
                meta.update(
                    prompt_tokens=usage.prompt_tokens, completion_tokens=usage.completion_tokens
                )
            if notes:
                meta["unsupported"] = notes
            if self.mode == "auto":
                self.active_mode = mode
            if elapsed > self._timeout_s:
                return ProposerReply.from_raw(
                    "",
                    observation,
                    meta=meta,
                    error=f"late answer: {elapsed:.2f} s > timeout {self._timeout_s:.2f} s",
                )
            stale = self._stale(observation, response, sent_wall)
            if stale is not None:
                return ProposerReply.from_raw("", observation, error=stale, meta=meta)
            try:
                raw, error, extra = self._raw(mode, response)
            except Exception as exc:  # malformed response objects
                err = f"malformed response: {type(exc).__name__}: {exc}"
                return ProposerReply.from_raw("", observation, error=err, meta=meta)
            meta.update(extra)
            return ProposerReply.from_raw(raw, observation, error=error, meta=meta)
        meta.update(latency_s=self._clock() - t0, unsupported=notes)
        return ProposerReply.from_raw(
            "",
            observation,
            meta=meta,
            error="the server supports none of the request modes: " + "; ".join(notes),
        )

    def close(self) -> None:
        """Close the HTTP client if this proposer made it. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._owns_client:
            self._client.close()


def _http_module(openai: Any) -> Any:
    """The HTTP library this openai release is built on (httpx2 in 3.x, httpx before)."""
    import importlib

    base = importlib.import_module("openai._base_client")
    for name in ("httpx2", "httpx"):
        module = getattr(base, name, None)
        if module is not None:
            return module
    raise MissingDependencyError("an injected HTTP transport", "openai", "httpx2")


def _status_message(exc: Any) -> str:
    body = getattr(exc, "body", None)  # the SDK unwraps {"error": {...}} already
    if isinstance(body, Mapping):
        for key in ("message", "error", "detail"):
            value = body.get(key)
            if isinstance(value, str) and value:
                return value[:300]
    return str(getattr(exc, "message", exc))[:300]


def _dump_call(call: Any) -> dict[str, Any]:
    if hasattr(call, "model_dump"):
        dumped = call.model_dump(mode="json", exclude_none=True)
        return dumped if isinstance(dumped, dict) else {}
    return dict(call) if isinstance(call, Mapping) else {}
