"""A rejection decided outside the gate (``Gate.reject``) records its decision latency."""

from __future__ import annotations

from typing import Any

from medvla_safety import Gate
from medvla_safety.analysis.conform import conform_records
from medvla_safety.runtime.audit import MemoryAuditSink
from medvla_safety.runtime.gate import Check, Reason
from tests.conftest import ready_state, triplet

TIMEOUT = Reason(Check.PROPOSER, "decision-timeout", "no answer within 120 s")


def gate_with_log(spec: Any) -> tuple[Gate, MemoryAuditSink]:
    sink = MemoryAuditSink()
    return Gate.from_spec(spec, allow_unverified=True, audit=sink), sink


def test_a_timeout_rejection_records_its_latency_and_conforms(spec: Any) -> None:
    gate, sink = gate_with_log(spec)
    d = gate.reject(ready_state(), TIMEOUT, "", latency_s=120.25)
    assert not d.allowed and d.halt and gate.latched  # a rejection like any other
    (record,) = [r for r in sink.records if r["kind"] == "decision"]
    assert record["latency_s"] == 120.25
    assert "shown" not in record  # the state recorded is the one shown; none was measured again
    assert record["decision"]["reasons"][0]["code"] == "decision-timeout"
    assert conform_records(sink.records, spec).ok


def test_a_rejection_without_a_latency_records_none(spec: Any) -> None:
    gate, sink = gate_with_log(spec)
    gate.reject(ready_state(), TIMEOUT, triplet("INSERT"))
    (record,) = [r for r in sink.records if r["kind"] == "decision"]
    assert "latency_s" not in record and "shown" not in record


def test_a_checked_decision_keeps_both_the_state_shown_and_its_latency(spec: Any) -> None:
    gate, sink = gate_with_log(spec)
    shown = ready_state()
    gate.check(ready_state(), triplet("ADJUST_FOCUS"), shown=shown, latency_s=8.5)
    (record,) = [r for r in sink.records if r["kind"] == "decision"]
    assert record["latency_s"] == 8.5 and record["shown"]["timestamp"] == shown["timestamp"]
