"""How the OpenAI-compatible proposer asks for a decision, and reads the answer, per mode.

``tools``, ``tool-enum``, ``json-schema`` and ``text`` (see :mod:`medvla_policy.openai_compat`):
what each adds to the request, which refusals mean "this server lacks the feature", and how the
triplet is read back out of a chat completion (content, tool calls, split-out reasoning).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from typing import Any, Final, Literal

from medvla_policy.model.grammar import TripletBounds
from medvla_safety.runtime.spec import Spec

Mode = Literal["auto", "tools", "tool-enum", "json-schema", "text"]

#: The ways of asking, in the order ``auto`` tries them.
MODES: Final[tuple[str, ...]] = ("tool-enum", "json-schema", "text", "tools")
AUTO_ORDER: Final = ("tool-enum", "json-schema", "text")
#: The single tool of ``tool-enum`` mode.
TOOL_NAME: Final = "propose_function"
_FEATURE_STATUS: Final = frozenset({400, 422})
#: What a 400/422 says when it is about a feature of the request mode, not the request itself.
_FEATURE_WORDS: Final = re.compile(
    r"tool|function[ _]?call|response[ _]format|json[ _]?schema|structured|guided|grammar"
    r"|unexpected field|not supported|unsupported|not implemented",
    re.IGNORECASE,
)
#: Where servers put the reasoning they split out of the content.
REASONING_FIELDS: Final = ("reasoning_content", "reasoning")
RETRY_STATUS: Final = frozenset({408, 409, 429, 500, 502, 503, 504})


class Unsupported(Exception):
    """The server rejected a feature of the request (move on in ``auto`` mode)."""


class Failed(Exception):
    """No usable answer (timeout, retries exhausted, server error)."""


def is_feature_error(status: int, message: str, mode: str) -> bool:
    """Whether a refusal is about the request mode's feature (move on) or the request itself."""
    if status == 501:
        return True
    if status not in _FEATURE_STATUS or mode == "text":  # text mode asks for no feature
        return False
    return _FEATURE_WORDS.search(message) is not None


def schema(names: Sequence[str], bounds: TripletBounds) -> dict[str, Any]:
    """The JSON Schema of a proposal: bounded ``think``/``answer``, ``function`` in ``names``."""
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


def with_mode(
    req: dict[str, Any], mode: str, names: Sequence[str], spec: Spec | None, bounds: TripletBounds
) -> None:
    """Add to the request ``req`` what ``mode`` asks the server for (tools, a schema, nothing)."""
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
                    "parameters": schema(names, bounds),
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
                "schema": schema(names, bounds),
            },
        }


def read_answer(mode: str, response: Any) -> tuple[str, str | None, dict[str, object]]:
    """The model's text from a chat completion in ``mode``, an error (or None), and notes."""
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
    tool_mode = mode in ("tools", "tool-enum")
    if calls and (tool_mode or not content.strip()):
        if not tool_mode:  # the server parsed a call out of a text or json-schema answer
            meta["tool_call_in_mode"] = mode
        return _from_calls(mode, [dump_call(c) for c in calls], meta)
    if tool_mode:
        meta["fell_back_to_content"] = True
    reasoning = _reasoning(message)
    if reasoning is not None:
        meta["reasoning_chars"] = len(reasoning)
        if mode != "json-schema" and "<think>" not in content:
            # The server moved <think>…</think> out of the content: put the triplet back
            # together as the model wrote it (the kernel parser judges the result).
            meta["reasoning_split"] = True
            return f"<think>{reasoning}</think>{content}", None, meta
    return content, None, meta


def _from_calls(
    mode: str, dumped: list[dict[str, Any]], meta: dict[str, object]
) -> tuple[str, str | None, dict[str, object]]:
    """The model's text from the tool calls of an answer (exactly one is required)."""
    if len(dumped) != 1:
        raw = json.dumps(dumped, ensure_ascii=False)
        return (
            raw,
            f"the server returned {len(dumped)} tool calls; exactly one is required",
            meta,
        )
    call = dumped[0]
    fn = call.get("function")
    name, args = (fn.get("name"), fn.get("arguments")) if isinstance(fn, dict) else (None, None)
    if mode == "tool-enum" and name != TOOL_NAME:
        raw = json.dumps(call, ensure_ascii=False)
        return raw, f"the server called tool {name!r}, not {TOOL_NAME!r}", meta
    if name == TOOL_NAME and mode != "tools":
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


def without_images(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The same messages with the image parts left out."""
    out = []
    for m in messages:
        content = m.get("content")
        if isinstance(content, list):
            m = dict(m, content=[c for c in content if c.get("type") != "image_url"])
        out.append(m)
    return out


def _reasoning(message: Any) -> str | None:
    """The reasoning a server split out of the content (an extra field of the message)."""
    extra = getattr(message, "model_extra", None) or {}
    for field in REASONING_FIELDS:
        value = extra.get(field, getattr(message, field, None))
        if isinstance(value, str) and value.strip():
            return value
    return None


def dump_call(call: Any) -> dict[str, Any]:
    """A tool call as plain JSON data (an SDK object or a mapping)."""
    if hasattr(call, "model_dump"):
        dumped = call.model_dump(mode="json", exclude_none=True)
        return dumped if isinstance(dumped, dict) else {}
    return dict(call) if isinstance(call, Mapping) else {}
