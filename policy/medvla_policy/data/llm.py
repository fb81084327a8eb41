"""The LLM side of the agents: one chat client over an OpenAI-compatible server.

Built on the same ``openai`` client as :mod:`medvla_policy.openai_compat` (the Robot Agent's LLM
variant *is* that proposer); retries are bounded, and a server that does not answer is a
:class:`~medvla_policy.data.errors.DatagenError` that says so. :meth:`ChatClient.check` is called
before a run writes anything, so an unreachable server fails fast and leaves nothing behind.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from medvla_policy.data.errors import DatagenError
from medvla_policy.transport import (
    CappedTransport,
    DeadlineExceeded,
    ResponseTooLarge,
    call_before,
    cause,
)

__all__ = ["AgentServer", "ChatClient"]

_RETRY_STATUS = frozenset({408, 409, 429, 500, 502, 503, 504})


class AgentServer:
    """Where the LLM agents are served (picklable: workers build their clients from it).

    Args:
        base_url: The server's ``/v1`` URL.
        model: The served model name.
        api_key: The key (local servers accept any).
        timeout_s: Deadline of one request, whole (a dripping or endless answer is cut).
        max_retries: Retries after a connection failure, a timeout, 408/409/429 or 5xx.
        transport: An HTTP transport (tests serve recorded responses through one).
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        *,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        max_retries: int = 2,
        transport: Any = None,
    ) -> None:
        self.base_url, self.model, self.api_key = base_url, model, api_key
        self.timeout_s, self.max_retries, self.transport = timeout_s, max_retries, transport

    def describe(self) -> dict[str, Any]:
        """What a summary records (no key)."""
        return {"base_url": self.base_url, "model": self.model}


class ChatClient:
    """Chat completions with bounded retries and clear failures.

    Args:
        server: The server.
        sleep: Pauses between retries (injected in tests).
    """

    def __init__(self, server: AgentServer, *, sleep: Callable[[float], None] = time.sleep) -> None:
        from medvla_policy.transport import http_module, import_openai

        openai = import_openai("the data generator's agent client (datagen --agent-server)")
        self._openai = openai
        self.server = server
        http = http_module(openai)
        self._capped = CappedTransport(
            server.transport if server.transport is not None else http.HTTPTransport(), http
        )
        http_client = http.Client(transport=self._capped)
        self._client = openai.OpenAI(
            api_key=server.api_key or "EMPTY",
            base_url=server.base_url,
            timeout=server.timeout_s,
            max_retries=0,
            http_client=http_client,
        )
        self._sleep = sleep

    def _call(self, what: str, fn: Callable[[], Any]) -> Any:
        openai = self._openai
        last = ""
        seconds = self.server.timeout_s
        for attempt in range(self.server.max_retries + 1):
            try:
                with self._capped.deadline(time.monotonic() + seconds):
                    return call_before(fn, seconds, f"the request to {self.server.base_url}")
            except DeadlineExceeded as exc:
                last = str(exc)
            except (openai.APIConnectionError, openai.APITimeoutError) as exc:
                big = cause(exc, ResponseTooLarge)
                if big is not None:
                    raise self._unusable(what, big) from None
                last = f"{type(exc).__name__}: {exc}"
            except openai.APIStatusError as exc:
                last = f"HTTP {exc.status_code}: {exc.message}"
                if exc.status_code not in _RETRY_STATUS:
                    break
            except (openai.OpenAIError, ValueError, RecursionError) as exc:
                # a body that is not the JSON it should be (deeply nested, not UTF-8, …)
                raise self._unusable(what, exc) from None
            if attempt < self.server.max_retries:
                self._sleep(min(0.5 * 2**attempt, 5.0))
        raise DatagenError(
            f"the agent server {self.server.base_url} ({self.server.model}) failed {what} after "
            f"{self.server.max_retries + 1} tries: {last}; check --agent-server and --agent-model, "
            "or leave them out to use the offline agents"
        )

    def _unusable(self, what: str, exc: BaseException) -> DatagenError:
        reason = f"{type(exc).__name__}: {str(exc)[:200]}"
        return DatagenError(
            f"the agent server {self.server.base_url} ({self.server.model}) gave an unusable "
            f"answer {what}: {reason}; check that --agent-server is an OpenAI-compatible /v1 URL"
        )

    def check(self) -> None:
        """Make sure the server answers (lists its models) before any work starts.

        Raises:
            DatagenError: It does not answer after the retries, or does not serve the model.
        """
        listed = self._call("to list its models", lambda: list(self._client.models.list()))
        names = [getattr(m, "id", None) for m in listed]
        if names and self.server.model not in names:
            raise DatagenError(
                f"the agent server {self.server.base_url} does not serve {self.server.model!r}; "
                f"it serves {', '.join(str(n) for n in names)}"
            )

    def complete(
        self,
        messages: Sequence[dict[str, Any]],
        *,
        temperature: float = 0.8,
        max_tokens: int = 96,
        seed: int | None = None,
    ) -> str:
        """The text of one completion.

        Raises:
            DatagenError: No answer after the retries, or an answer without text.
        """
        kwargs: dict[str, Any] = {
            "model": self.server.model,
            "messages": list(messages),
            "temperature": temperature,
            "max_tokens": max_tokens,
        }
        if seed is not None:
            kwargs["seed"] = seed
        resp = self._call("a completion", lambda: self._client.chat.completions.create(**kwargs))
        choices = getattr(resp, "choices", None) or []
        text = getattr(getattr(choices[0], "message", None), "content", None) if choices else None
        if not isinstance(text, str) or not text.strip():
            raise DatagenError(f"the agent server {self.server.base_url} answered without text")
        return text

    def close(self) -> None:
        """Close the HTTP connections."""
        self._client.close()
