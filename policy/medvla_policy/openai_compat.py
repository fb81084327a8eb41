"""A vision-language model behind an OpenAI-compatible server (``openai-v1``).

Talks to vLLM, SGLang, Ollama, llama.cpp's server (or OpenAI) through the ``openai`` client:
the state-aware prompt of :mod:`medvla_policy.prompt`, both camera views as PNG data URLs, and one
of these ways of asking for the decision (``mode``):

* ``"tools"``: one tool per admitted function (no parameters), ``tool_choice="required"``;
* ``"tool-enum"``: one tool ``propose_function`` whose ``function`` argument is an enum of the
  admitted names (with bounded ``think``/``answer``), forced by name;
* ``"json-schema"``: structured output, ``response_format`` with the same schema;
* ``"text"``: the plain triplet;
* ``"auto"`` (default): ``tool-enum``, then ``json-schema``, then ``text``, moving on when the
  server says it does not support a feature (HTTP 400/422 naming tools, tool choice, response
  format or structured output, or 501), and remembering what worked. A 400/422 that is about
  the request itself (a wrong model name, an over-long prompt, any 4xx in ``text`` mode, which
  asks for no feature) fails that decision with the server's own text and is not remembered.

Servers that split the reasoning out (vLLM's and SGLang's reasoning parsers, ``transformers
serve`` for Qwen-family models: ``<think>…</think>`` moved to ``message.reasoning_content`` or
``message.reasoning``) get the triplet rebuilt from the two fields; a tool call the server parsed
out of a text or json-schema answer is read as the answer. On the first decision with images the
proposer asks once more without them (one token): a server that reports the same prompt tokens
both ways is serving the model text-only, and every decision fails closed.

The admitted names follow ``constraint`` as in :mod:`medvla_policy.model.grammar`: F(s_t) for
``state``, every function for ``syntax`` and ``off``. The server may still answer anything; the
kernel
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
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from medvla_policy.errors import ProposerOptionError
from medvla_policy.model.grammar import ConstraintMode, TripletBounds, constrained_functions
from medvla_policy.model.images import FrameError, to_data_url
from medvla_policy.openai_modes import (
    AUTO_ORDER,
    MODES,
    REASONING_FIELDS,
    RETRY_STATUS,
    TOOL_NAME,
    Failed,
    Mode,
    Unsupported,
    is_feature_error,
    read_answer,
    with_mode,
    without_images,
)
from medvla_policy.prompt import (
    PROMPT_VERSION,
    build_prompt,
    openai_messages,
    present_frames,
    spec_for,
)
from medvla_policy.transport import (
    DEFAULT_MAX_RESPONSE_BYTES,
    CappedTransport,
    DeadlineExceeded,
    ResponseTooLarge,
    call_before,
    cause,
    http_module,
    import_openai,
    status_message,
)
from medvla_safety.runtime.loop import ProposerInput, ProposerReply
from medvla_safety.runtime.spec import Spec, load_spec

__all__ = ["MODES", "REASONING_FIELDS", "TOOL_NAME", "OpenAICompatibleProposer"]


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
        max_clock_skew_s: When set, an answer whose ``created`` time (whole seconds) is older
            than the second the request was sent in by more than this is stale.
        check_images: On the first decision with images, ask once more without them (one
            token) and fail closed if the server reports the same prompt tokens both ways
            (it is serving the model text-only and drops the images).
        extra_body: Extra JSON fields for server-specific options.
        spec: Spec used for the prompt's descriptions (default: the observation's spec).
        client: An ``openai.OpenAI`` client to use as is.
        http_client: An HTTP client for the openai client to use (``httpx2.Client`` with
            openai 3.x, ``httpx.Client`` before), e.g. for proxies.
        transport: A transport of that HTTP library (e.g. ``httpx2.MockTransport``) for a new
            client; how the tests serve recorded responses without a network.
        max_response_bytes: The largest response body read (default 4 MiB); a larger or
            endless one ends the attempt. It applies to the client this proposer makes (not
            to a ``client`` or ``http_client`` passed in).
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
        check_images: bool = True,
        extra_body: Mapping[str, Any] | None = None,
        spec: Spec | str | None = None,
        client: Any = None,
        http_client: Any = None,
        transport: Any = None,
        max_response_bytes: int = DEFAULT_MAX_RESPONSE_BYTES,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        openai = import_openai()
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
        if max_response_bytes < 1:
            raise ProposerOptionError(self.id, "max_response_bytes", "must be at least 1")
        if max_clock_skew_s is not None and not max_clock_skew_s >= 0:
            raise ProposerOptionError(self.id, "max_clock_skew_s", "must be 0 or more (seconds)")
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
        #: None until checked; then whether the server reads the images it is sent.
        self.images_read: bool | None = None if check_images else True
        self._image_check: dict[str, object] = {}
        self._extra_body = dict(extra_body or {})
        self._spec = load_spec(spec) if spec is not None else None
        self._sleep, self._clock, self._wall = sleep, clock, wall_clock
        self._owns_client = client is None
        self._capped: CappedTransport | None = None
        if client is None and http_client is None:
            http = http_module(openai)
            self._capped = CappedTransport(
                transport if transport is not None else http.HTTPTransport(),
                http,
                max_response_bytes=max_response_bytes,
                clock=clock,
            )
            http_client = http.Client(transport=self._capped)
        if client is None:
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
        with_mode(req, mode, names, spec, self.bounds)
        if self._extra_body:
            req["extra_body"] = dict(self._extra_body)
        return req

    def _call(self, req: dict[str, Any], deadline: float, mode: str) -> tuple[Any, int]:
        openai = self._openai
        last = "no attempt was made"
        attempts = 0
        for attempt in range(self._max_retries + 1):
            remaining = deadline - self._clock()
            if remaining <= 0:
                raise Failed(f"timed out after {attempts} attempt(s); last error: {last}")
            attempts += 1
            try:
                client = self._client.with_options(timeout=remaining, max_retries=0)
                return self._bounded(client, req, deadline, remaining), attempts
            except DeadlineExceeded:
                last = f"no complete answer within the decision's {self._timeout_s:.2f} s"
                raise Failed(f"timed out after {attempts} attempt(s); last error: {last}") from None
            except openai.APIStatusError as exc:
                status = int(exc.status_code)
                message = status_message(exc)
                last = f"HTTP {status}: {message}"
                if is_feature_error(status, message, mode):
                    raise Unsupported(last) from exc
                if status not in RETRY_STATUS:
                    raise Failed(f"server refused the request ({last})") from exc
            except openai.APITimeoutError:
                last = "request timed out"
            except openai.APIConnectionError as exc:
                big = cause(exc, ResponseTooLarge)
                if big is not None:
                    raise Failed(f"unusable response: {big}") from exc
                if cause(exc, DeadlineExceeded) is not None:
                    last = "the answer was still arriving at the decision's deadline"
                    raise Failed(
                        f"timed out after {attempts} attempt(s); last error: {last}"
                    ) from exc
                last = f"connection failed: {exc}"
            except openai.OpenAIError as exc:  # malformed bodies and other client errors
                raise Failed(f"unusable response: {type(exc).__name__}: {exc}") from exc
            if attempt < self._max_retries:
                pause = min(self._backoff * 2**attempt, max(0.0, deadline - self._clock()))
                if pause > 0:
                    self._sleep(pause)
        raise Failed(f"no answer after {attempts} attempt(s); last error: {last}")

    def _bounded(self, client: Any, req: dict[str, Any], deadline: float, remaining: float) -> Any:
        """One request, ended at the decision's deadline whatever the server does."""
        capped = self._capped

        def create() -> Any:
            if capped is None:
                return client.chat.completions.create(**req)
            with capped.deadline(deadline):
                return client.chat.completions.create(**req)

        return call_before(create, remaining, "the request")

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
        # ``created`` is whole seconds (servers write int(time.time())): compare it with the
        # send time rounded down, or an answer made in the same second looks up to 1 s old.
        sent = math.floor(sent_wall)
        if skew is not None and isinstance(created, int | float) and created < sent - skew:
            return (
                f"stale answer: created at {created:.0f}, {sent - created:.0f} s before the request"
            )
        return None

    def _check_images(
        self, req: dict[str, Any], mode: str, with_images: object, deadline: float
    ) -> str | None:
        """Ask again without the images (one token) and compare the prompt tokens.

        Returns the error when the server dropped them. Undecided (no usage reported, the
        probe failed) leaves :attr:`images_read` unset, so a later decision checks again.
        """
        if not isinstance(with_images, int) or isinstance(with_images, bool):
            self._image_check = {"skipped": "the server reports no prompt tokens"}
            return None
        probe = dict(req, messages=without_images(req["messages"]), max_tokens=1)
        try:
            response, _ = self._call(probe, deadline, mode)
            without = response.usage.prompt_tokens
        except Exception as exc:  # Failed, Unsupported, a malformed answer
            self._image_check = {"skipped": f"the probe without images failed: {exc}"[:300]}
            return None
        if not isinstance(without, int) or isinstance(without, bool):
            self._image_check = {"skipped": "the probe reported no prompt tokens"}
            return None
        self._image_check = {"with_images": with_images, "without_images": without}
        self.images_read = with_images > without
        return None if self.images_read else self._blind_error()

    def _blind_error(self) -> str:
        c = self._image_check
        return (
            f"the server ignores the images: {c.get('with_images')} prompt tokens with them, "
            f"{c.get('without_images')} without (it serves {self.model!r} as a text-only model; "
            "load it with its processor, e.g. transformers serve --trust-remote-code)"
        )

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
        meta["images_sent"] = len(urls)
        if urls and self.images_read is False:
            meta["image_check"] = dict(self._image_check)
            return ProposerReply.from_raw("", observation, error=self._blind_error(), meta=meta)
        messages = openai_messages(prompt, urls)
        spec = spec_for(observation, spec)
        modes = [self.active_mode] if self.active_mode else list(AUTO_ORDER)
        attempts = 0
        notes: list[str] = []
        for mode in modes:
            assert mode is not None
            sent_wall = self._wall()
            req = self._request(mode, messages, names, spec)
            try:
                response, n = self._call(req, deadline, mode)
            except Unsupported as exc:
                notes.append(f"{mode}: {exc}")
                attempts += 1
                continue
            except Failed as exc:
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
            if urls and self.images_read is None:
                blind = self._check_images(req, mode, meta.get("prompt_tokens"), deadline)
                meta["image_check"] = dict(self._image_check)
                elapsed = self._clock() - t0
                meta["latency_s"] = elapsed
                if blind is not None:
                    return ProposerReply.from_raw("", observation, error=blind, meta=meta)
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
                raw, error, extra = read_answer(mode, response)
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
