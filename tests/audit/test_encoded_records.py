"""A decision record encoded once is written exactly as the record encoded whole.

The gate's records are made by ``decision_entry``: ``decision_record``'s fields, with their
canonical encoding attached (an ``EncodedRecord``), so the JSONL log seals them without
encoding them again. These tests hold the sealed record and its line to those of
``decision_record``'s plain dict (``seal``, the general definition), for odd values too, and
check that a changed record is encoded whole again.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from medvla_safety.runtime.audit.chain import GENESIS, EncodedRecord, canonical, seal, seal_line
from medvla_safety.runtime.audit.records import (
    MAX_ITEMS,
    MAX_TEXT,
    UNSET,
    decision_entry,
    decision_record,
    render,
)
from medvla_safety.runtime.audit.sinks import JsonlAuditLog, MemoryAuditSink
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.gate.decision import Check, HaltStep, Reason, make_decision
from medvla_safety.runtime.spec.ref import SpecRef
from tests.audit.test_chain_encoding import SCALARS, VALUES, Number, Text
from tests.conftest import ready_state, triplet

REF = SpecRef("x-v1", "1.0.0", "0" * 64)
PLAIN = (
    st.none()
    | st.booleans()
    | st.integers(-(10**61), 10**61)
    | st.floats()
    | st.text(max_size=6)
    | st.just("a" * (MAX_TEXT + 1))
)
STATE_KEYS = st.sampled_from(["camera_ok", "exposure", "timestamp", "é", "a" * 201]) | st.text(
    max_size=3
)
STATES = (
    st.dictionaries(STATE_KEYS, PLAIN, max_size=6)
    | st.dictionaries(STATE_KEYS, VALUES, max_size=4)
    | st.builds(lambda n: {f"k{i}": i for i in range(n)}, st.integers(MAX_ITEMS - 1, MAX_ITEMS + 1))
    | VALUES
)
REASONS = st.builds(
    Reason,
    st.sampled_from(list(Check)),
    st.text(max_size=5),
    st.text(max_size=8),
    st.none() | st.text(max_size=5),
)
DECISIONS = st.builds(
    lambda allowed, function, reasons, halt, notes: make_decision(
        allowed, function, tuple(reasons), 1, REF, None, tuple(halt), 0.0, tuple(notes)
    ).to_json(),
    st.booleans(),
    st.none() | st.sampled_from(["INSERT", "E_STOP"]) | st.builds(Text, st.just("INSERT")),
    st.lists(REASONS, max_size=2),
    st.lists(st.builds(HaltStep, st.text(max_size=4), st.booleans()), max_size=2),
    st.lists(REASONS, max_size=1),
) | st.dictionaries(st.text(max_size=3), VALUES, max_size=3)


@settings(max_examples=500, deadline=None)
@given(
    state=STATES,
    proposal=SCALARS,
    decision=DECISIONS,
    seq=st.integers(0, 10**6) | st.booleans(),
    time=st.floats() | st.integers(0, 5),
    certificate=st.none() | st.just("c" * 64) | st.builds(Text, st.just("c")),
    opened=st.none() | st.integers(1, 9) | st.just(True),
    shown=st.just(UNSET) | STATES,
    latency=st.none() | st.floats(),
    key=st.sampled_from([None, b"k" * 16]),
)
def test_an_encoded_decision_record_seals_to_the_same_record_and_line(
    state: Any,
    proposal: Any,
    decision: Any,
    seq: Any,
    time: Any,
    certificate: Any,
    opened: Any,
    shown: Any,
    latency: Any,
    key: bytes | None,
) -> None:
    fields = {
        "seq": seq,
        "time": time,
        "spec": REF,
        "certificate": certificate,
        "state": state,
        "proposal": proposal,
        "decision": decision,
        "opened": opened,
    }
    if shown is not UNSET:
        fields |= {"shown": shown, "latency_s": latency}
    plain = decision_record(**fields)
    entry = decision_entry(**fields)
    assert canonical(seal(entry, "p" * 64, key)) == canonical(seal(plain, "p" * 64, key))
    sealed, line = seal_line(entry, "p" * 64, key)
    expected = seal(plain, "p" * 64, key)
    assert sealed == expected
    assert line == (canonical(expected) + "\n").encode("ascii")


def test_a_plain_record_is_encoded_once_and_render_keeps_its_state_as_it_is() -> None:
    state = ready_state(timestamp=12.5)
    entry = decision_entry(
        seq=1,
        time=12.5,
        spec=REF,
        certificate=None,
        state=state,
        proposal=triplet("INSERT"),
        decision={"allowed": True, "function": "INSERT", "reasons": [], "halt": []},
    )
    assert type(entry) is EncodedRecord and entry.groups is not None
    assert entry["state"] == render(state) == state and entry["state"] is not state


def test_a_changed_record_is_encoded_whole_again() -> None:
    fields: dict[str, Any] = {
        "seq": 1,
        "time": 1.0,
        "spec": REF,
        "certificate": None,
        "state": {"x": 1.0},
        "proposal": "p",
        "decision": {"allowed": True, "function": "E_STOP", "reasons": [], "halt": []},
    }
    changes: list[Callable[[dict[str, Any]], object]] = [
        lambda r: r.__setitem__("state", {"x": 2.0}),
        lambda r: r.__delitem__("certificate"),
        lambda r: r.pop("proposal"),
        lambda r: r.update(extra=math.nan),
        lambda r: r.setdefault("extra", 1),
        lambda r: r.__ior__({"kind": "other"}),
        lambda r: r.popitem(),
        lambda r: r.clear(),
    ]
    for change in changes:
        entry = decision_entry(**fields)
        assert isinstance(entry, EncodedRecord)
        change(entry)
        assert entry.groups is None
        assert seal_line(entry, "p" * 64) == seal_line(dict(entry), "p" * 64)


def test_a_gate_writes_the_lines_the_general_seal_writes(spec: Any, tmp_path: Path) -> None:
    """The whole path: the JSONL log (records encoded once) against the in-memory sink."""
    now = [1000.0]
    memory = MemoryAuditSink()
    path = tmp_path / "audit.jsonl"
    gates = [
        Gate.from_spec(spec, allow_unverified=True, clock=lambda: now[0], audit=sink)
        for sink in (JsonlAuditLog(path), memory)
    ]
    steps = [("ALIGN_NEEDLE", {}), ("INSERT", {}), ("INSERT", {"focus": math.nan})]
    steps += [("E_STOP", {"exposure": 2.0}), ("bogus", {})]
    for function, change in steps:
        now[0] += 5.0
        for gate in gates:
            state = ready_state(**{**gate.controlled, "timestamp": now[0] - 0.1, **change})
            gate.check(state, triplet(function), shown=state, latency_s=0.25)
        if gates[0].latched:
            for gate in gates:
                gate.reset(operator="ana", reason="checked")
    gates[0].close()
    written = path.read_text(encoding="ascii").splitlines()
    assert written == memory.lines() and len(written) == 8


def test_every_odd_value_after_every_kind_of_plain_one_is_encoded_as_render_makes_it() -> None:
    """The plain-state encoder is made for the value types it first sees; any other value
    for a key, seen later, must still be written as render writes it."""
    odd = [math.nan, math.inf, -math.inf, 10**61, "a" * (MAX_TEXT + 1), Text("x"), 1, True]
    odd += [Number(1.0), [1.5], {"a": 1}, (1,), None, "é", -0.0, 2.5, False, 10**60]
    for first in (True, 1.5, 3, "s", None):
        for value in odd:
            fields: dict[str, Any] = {
                "seq": 1,
                "time": 1.0,
                "spec": REF,
                "certificate": None,
                "proposal": "p",
                "decision": {"allowed": True, "function": "E_STOP", "reasons": [], "halt": []},
            }
            keys = (f"k-{type(first).__name__}", "z")
            decision_entry(**fields, state={keys[0]: first, "z": 1.0})  # makes the encoder
            state = {keys[0]: value, "z": 1.0}
            entry = decision_entry(**fields, state=state)
            plain = decision_record(**fields, state=state)
            assert seal_line(entry, GENESIS) == seal_line(plain, GENESIS), (first, value)


def test_a_latency_without_a_state_shown_is_encoded_too(monkeypatch: Any) -> None:
    """Each optional field is encoded on its own (a record may carry latency_s alone)."""
    import medvla_safety.runtime.audit.records as records

    made = records.decision_record

    def latency_only(**fields: Any) -> dict[str, Any]:
        rec = made(**fields)
        rec["latency_s"] = 0.5
        return rec

    monkeypatch.setattr(records, "decision_record", latency_only)
    fields: dict[str, Any] = {
        "seq": 2,
        "time": 3.0,
        "spec": REF,
        "certificate": None,
        "state": {"x": 1.0},
        "proposal": "p",
        "decision": {"allowed": False, "function": None, "reasons": [], "halt": []},
    }
    entry = records.decision_entry(**fields)
    assert isinstance(entry, EncodedRecord) and entry["latency_s"] == 0.5
    assert seal_line(entry, GENESIS) == seal_line(dict(entry), GENESIS)
