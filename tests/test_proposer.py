"""What a proposer is shown and its reply are the dataclasses' values, however they are built.

``make_input`` (the fuzzer's one input per decision) and ``ProposerReply.from_raw`` build
their values without the frozen dataclasses' per-field ``setattr``: the values must be the
constructors' own (equal, same hash and repr, same fields), and a subclass of the reply is
still built by its own constructor.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from medvla_safety.runtime.gate.proposal import ParseFailure, parse_proposal
from medvla_safety.runtime.proposer import ProposerInput, ProposerReply, make_input

FUNCTIONS = ("E_STOP", "INSERT")
RAW = st.sampled_from(
    [
        "<think>t</think><answer>a</answer><function>INSERT</function>",
        '{"function": "E_STOP"}',
        "",
        "<function>nope</function>",
    ]
) | st.text(max_size=20)


def _shown(oid: int) -> ProposerInput:
    return ProposerInput(
        observation_id=oid,
        images=(),
        instruction="go",
        state={"x": 1},
        allowed=frozenset({"E_STOP"}),
        functions=FUNCTIONS,
        spec_id="x-v1",
    )


def test_make_input_is_the_constructor() -> None:
    fields = dict(
        observation_id=3,
        images=("frame",),
        instruction="insert",
        state={"x": 1.5},
        allowed=frozenset({"E_STOP"}),
        functions=FUNCTIONS,
        spec_id="x-v1",
    )
    made, built = make_input(**fields), ProposerInput(**fields)  # type: ignore[arg-type]
    assert made == built and repr(made) == repr(built)
    assert dataclasses.astuple(made) == dataclasses.astuple(built)
    assert vars(made) == vars(built)


@settings(max_examples=200, deadline=None)
@given(
    raw=RAW,
    oid=st.integers(0, 10),
    error=st.none() | st.text(max_size=5),
    meta=st.none() | st.just({}) | st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
def test_a_reply_from_raw_is_the_constructors_value(
    raw: str, oid: int, error: str | None, meta: dict[str, Any] | None
) -> None:
    reply = ProposerReply.from_raw(raw, _shown(oid), error=error, meta=meta)
    parsed = (
        ParseFailure("proposer-error", error)
        if error is not None
        else parse_proposal(raw, FUNCTIONS)
    )
    expected = ProposerReply(raw, parsed, oid, error, dict(meta or {}))
    assert reply == expected and repr(reply) == repr(expected) and vars(reply) == vars(expected)
    assert type(reply) is ProposerReply
    if meta is not None:
        assert reply.meta is not meta  # a copy, as before


class _Reply(ProposerReply):
    built = 0

    def __init__(self, *args: Any) -> None:
        type(self).built += 1
        super().__init__(*args)


def test_a_subclass_of_the_reply_is_built_by_its_own_constructor() -> None:
    reply = _Reply.from_raw('{"function": "E_STOP"}', _shown(1))
    assert type(reply) is _Reply and _Reply.built == 1 and reply.function == "E_STOP"
