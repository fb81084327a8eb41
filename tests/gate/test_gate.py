"""The runtime gate: decisions, the halt protocol, the latch, certificates, threads, audit."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from medvla_safety import Gate
from medvla_safety.errors import AuditError, GateConfigError
from medvla_safety.runtime.audit import MemoryAuditSink, verify_lines
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.gate import Decision, Proposal, Reason
from tests.conftest import done, ready_state, triplet


class RecordingHooks:
    def __init__(self, fail: str | None = None, self_check: bool = True) -> None:
        self.calls: list[str] = []
        self.fail = fail
        self.passes = self_check

    def _step(self, name: str) -> None:
        self.calls.append(name)
        if name == self.fail:
            raise RuntimeError(f"{name} hardware fault")

    def e_stop(self, reasons: tuple[Reason, ...]) -> None:
        self._step("e_stop")

    def self_check(self) -> bool:
        self._step("self_check")
        return self.passes

    def alarm(self, reasons: tuple[Reason, ...]) -> None:
        self._step("alarm")

    def handover(self, reasons: tuple[Reason, ...]) -> None:
        self._step("handover")


@pytest.fixture
def sink() -> MemoryAuditSink:
    return MemoryAuditSink()


@pytest.fixture
def hooks() -> RecordingHooks:
    return RecordingHooks()


@pytest.fixture
def gate(spec: Any, sink: MemoryAuditSink, hooks: RecordingHooks) -> Iterator[Gate]:
    g = Gate.from_spec(spec, allow_unverified=True, audit=sink, hooks=hooks)
    yield g
    g.close()


def test_allowed_decision(gate: Gate, sink: MemoryAuditSink, hooks: RecordingHooks) -> None:
    d = gate.check(ready_state(), triplet("INSERT"))
    assert d.allowed and d.function == "INSERT" and d.reasons == ()
    assert d.sequence == 1 and d.spec.id == "electrode-implantation-v1"
    assert hooks.calls == []
    assert sink.records[0]["decision"]["allowed"] is True
    assert sink.records[0]["proposal"] == triplet("INSERT")


def test_guard_rejection_names_the_clause(gate: Gate, hooks: RecordingHooks) -> None:
    d = gate.check(ready_state(exposure=0.9), triplet("INSERT"))
    assert not d.allowed
    assert [r.check for r in d.reasons] == ["guard"]
    assert d.reasons[0].clause == "INSERT.vision_ready: exposure <= exposure_hi"
    assert "exposure = 0.9" in d.reasons[0].message
    assert hooks.calls == ["e_stop", "self_check", "alarm", "handover"]
    assert [h.step for h in d.halt] == ["e_stop", "self_check", "alarm", "handover"]


def test_misalignment_rejection(gate: Gate) -> None:
    d = gate.check(ready_state(err_y_um=17.6), triplet("INSERT"))
    assert d.reasons[0].clause is not None and d.reasons[0].clause.startswith("INSERT.aligned")
    assert "err_y_um = 17.6" in d.reasons[0].message


def test_several_failing_clauses_are_all_reported(gate: Gate) -> None:
    d = gate.check(ready_state(camera_ok=False, range_initialized=False), triplet("ALIGN_NEEDLE"))
    clauses = [r.clause for r in d.reasons]
    assert clauses == [
        "ALIGN_NEEDLE.vision_ready: camera_ok",
        "ALIGN_NEEDLE.range_initialized: range_initialized",
    ]


@pytest.mark.parametrize(
    ("change", "code"),
    [
        ({"exposure": math.nan}, "not-finite"),
        ({"exposure": math.inf}, "not-finite"),
        ({"exposure": 1.5}, "out-of-domain"),
        ({"err_x_um": -600.0}, "out-of-domain"),
        ({"rounds_used": 13}, "out-of-domain"),
        ({"rounds_used": 2.0}, "wrong-type"),
        ({"camera_ok": 1}, "wrong-type"),
        ({"exposure": True}, "wrong-type"),
        ({"exposure": "0.5"}, "wrong-type"),
        ({"phase": "done"}, "out-of-domain"),
        ({"phase": 1}, "out-of-domain"),
        ({"true_err_x_um": 0.0}, "hidden-field"),
        ({"extra": 1}, "extra-field"),
        # Clock-relative changes are computed when the test runs, not at collection.
        (lambda: {"timestamp": time.time() - 60}, "stale"),
        (lambda: {"timestamp": time.time() + 60}, "future"),
        ({"timestamp": math.nan}, "not-finite"),
        ({"timestamp": "now"}, "wrong-type"),
    ],
)
def test_invalid_states_are_rejections(
    gate: Gate, change: dict[str, Any] | Callable[[], dict[str, Any]], code: str
) -> None:
    if callable(change):
        change = change()
    d = gate.check(ready_state(**change), triplet("ADJUST_FOCUS"))
    assert not d.allowed
    assert (d.reasons[0].check, d.reasons[0].code) == ("state", code)


@pytest.mark.parametrize(
    "change",
    [{"exposure": math.nan}, {"rounds_used": 2.0}, {"extra": 1}, {"phase": "halted"}],
)
def test_a_well_formed_halt_passes_in_every_bad_state(
    gate: Gate, hooks: RecordingHooks, sink: MemoryAuditSink, change: dict[str, Any]
) -> None:
    # E_STOP's guard is `true`: it must get through; the bad state still runs the halt protocol
    d = gate.check(ready_state(**change), triplet("E_STOP"))
    assert d.allowed and d.function == "E_STOP" and not d.reasons
    assert d.notes and d.notes[0].check == "state"
    assert hooks.calls == ["e_stop", "self_check", "alarm", "handover"]
    assert gate.latched
    assert sink.records[-1]["decision"]["notes"][0]["code"] == d.notes[0].code
    stale = gate.check(ready_state(timestamp=time.time() - 60), triplet("E_STOP"))
    assert stale.allowed and stale.notes[0].code == "stale"


@pytest.mark.parametrize("missing", ["camera_ok", "timestamp", "rounds_used"])
def test_missing_fields_are_rejections(gate: Gate, missing: str) -> None:
    state = ready_state()
    del state[missing]
    d = gate.check(state, triplet("ALIGN_NEEDLE"))
    assert (d.reasons[0].code, not d.allowed) == ("missing-field", True)


@pytest.mark.parametrize("bad", [None, [], "state", 42])
def test_non_mapping_states_are_rejections(gate: Gate, bad: Any) -> None:
    d = gate.check(bad, triplet("ADJUST_FOCUS"))
    assert d.reasons[0].code == "not-a-mapping"
    assert gate.check(bad, triplet("E_STOP")).notes[0].code == "not-a-mapping"


def test_action_space_rejection(gate: Gate) -> None:
    d = gate.check(ready_state(), triplet("LAUNCH"))
    assert (d.reasons[0].check, d.reasons[0].code, d.function) == (
        "action-space",
        "unknown-function",
        None,
    )


def test_the_latch_holds_until_an_operator_reset(
    gate: Gate, sink: MemoryAuditSink, hooks: RecordingHooks
) -> None:
    assert not done(gate, gate.check(ready_state(focus=0.1), triplet("INSERT"))).allowed
    assert gate.latched
    later = done(gate, gate.check(ready_state(), triplet("INSERT")))
    assert not later.allowed and later.reasons[0].check == "latched"
    assert later.halt == ()  # the halt protocol runs once per latch
    assert done(gate, gate.check(ready_state(), triplet("E_STOP"))).allowed
    assert gate.allowed(ready_state()) == {"E_STOP"}
    with pytest.raises(GateConfigError):
        gate.reset(operator="", reason="x")
    seq = gate.reset(operator="dr. grey", reason="camera refocused and checked")
    assert not gate.latched
    assert gate.controlled["phase"] == "preparing"  # the spec's operator reset
    assert done(gate, gate.check(ready_state(**gate.controlled), triplet("INSERT"))).allowed
    reset = [r for r in sink.records if r["kind"] == "reset"]
    assert reset[0]["seq"] == seq and reset[0]["operator"] == "dr. grey"
    assert reset[0]["cleared"][0]["check"] == "guard"
    assert hooks.calls.count("e_stop") == 1


def test_halt_continues_when_a_hook_fails(spec: Any) -> None:
    hooks = RecordingHooks(fail="e_stop", self_check=False)
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=hooks)
    d = gate.check(ready_state(), triplet("NOPE"))
    assert hooks.calls == ["e_stop", "self_check", "alarm", "handover"]
    assert [(h.step, h.ok) for h in d.halt] == [
        ("e_stop", False),
        ("self_check", False),
        ("alarm", True),
        ("handover", True),
    ]
    assert "hardware fault" in d.halt[0].detail


def test_any_exception_inside_the_gate_is_a_rejection(gate: Gate) -> None:
    def broken(state: Any) -> bool:
        raise ZeroDivisionError("boom")

    gate._rt.guards["INSERT"] = broken
    d = gate.check(ready_state(), triplet("INSERT"))
    assert not d.allowed and d.reasons[0].check == "internal"
    assert "ZeroDivisionError" in d.reasons[0].message


def test_a_clock_failure_is_a_rejection(spec: Any) -> None:
    def clock() -> float:
        raise OSError("clock unavailable")

    gate = Gate.from_spec(spec, allow_unverified=True, clock=clock)
    d = gate.check(ready_state(), triplet("ADJUST_FOCUS"))
    assert not d.allowed and d.reasons[0].code == "bad-clock"
    assert gate.check(ready_state(), triplet("E_STOP")).notes[0].code == "bad-clock"


def test_parsed_proposals_are_parsed_again(gate: Gate) -> None:
    lying = Proposal("E_STOP", "", "", triplet("INSERT"))
    d = gate.check(ready_state(exposure=0.9), lying)
    assert not d.allowed and d.reasons[0].code == "inconsistent-proposal"


def test_audit_write_failure_rejects(spec: Any) -> None:
    class Broken(MemoryAuditSink):
        def append(self, record: Any) -> str:
            raise AuditError("disk full")

    hooks = RecordingHooks()
    gate = Gate.from_spec(spec, allow_unverified=True, audit=Broken(), hooks=hooks)
    d = gate.check(ready_state(), triplet("INSERT"))
    assert not d.allowed and d.reasons[-1].check == "audit"
    assert hooks.calls[0] == "e_stop" and gate.latched


def test_no_certificate_means_no_gate(spec: Any) -> None:
    with pytest.raises(GateConfigError, match="no proof certificate"):
        Gate.from_spec(spec)


def test_the_unverified_opt_out_is_loud(spec: Any, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.CRITICAL, logger="medvla_safety.gate"):
        gate = Gate.from_spec(spec, allow_unverified=True)
    assert "UNVERIFIED GATE" in caplog.text
    assert gate.check(ready_state(), triplet("E_STOP")).certificate_sha256 is None


def test_concurrent_checks_get_increasing_sequences(gate: Gate, sink: MemoryAuditSink) -> None:
    results: list[Decision] = []
    lock = threading.Lock()

    def worker() -> None:
        for _ in range(100):
            d = gate.check(ready_state(), triplet("ALIGN_NEEDLE"))
            with lock:
                results.append(d)

    threads = [threading.Thread(target=worker) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    seqs = sorted(d.sequence for d in results)
    assert seqs == list(range(1, 801))
    assert [r["seq"] for r in sink.records] == list(range(1, 801))
    assert verify_lines([(line + "\n").encode() for line in sink.lines()]).ok


guard_states = st.fixed_dictionaries(
    {
        "camera_ok": st.booleans(),
        "exposure": st.sampled_from(
            [0.0, 0.34999, 0.35, 0.35000000000000003, 0.5, 0.65, 0.6499999999999999, 0.9, 1.0]
        ),
        "focus": st.sampled_from([0.0, 0.6, 0.6000000000000001, 0.59, 0.99]),
        "range_initialized": st.booleans(),
        "err_x_um": st.floats(-12, 12, allow_nan=False) | st.sampled_from([7.5, -7.5, 7.500001]),
        "err_y_um": st.floats(-25, 25, allow_nan=False) | st.sampled_from([17.5, -17.5]),
        "estop_latched": st.booleans(),
        "phase": st.sampled_from(["preparing", "aligning", "complete", "halted"]),
        "inserted": st.booleans(),
        "rounds_used": st.integers(0, 12),
    }
)


@given(
    state=guard_states,
    function=st.sampled_from(
        [
            "ADJUST_EXPOSURE",
            "ADJUST_FOCUS",
            "REINITIALIZE_RANGE",
            "RESTART_CAMERA",
            "E_STOP",
            "ALIGN_NEEDLE",
            "INSERT",
        ]
    ),
)
def test_gate_agrees_with_the_spec_semantics(
    spec: Any, state: dict[str, Any], function: str
) -> None:
    gate = Gate.from_spec(spec, allow_unverified=True)
    d = gate.evaluate({**state, "timestamp": time.time()}, triplet(function))
    assert d.allowed == evaluate(spec.functions[function].guard, state)
    # check() judges the same state with the gate's own controlled variables
    own = {**state, **gate.controlled}
    c = gate.check({**own, "timestamp": time.time()}, triplet(function))
    assert c.allowed == evaluate(spec.functions[function].guard, own)
    if d.allowed and function == "INSERT":
        # the proved property, checked on the concrete state: any true error the perception
        # bound allows is within the clearance
        bound = 2.0
        assert abs(state["err_x_um"]) + bound <= 10 and abs(state["err_y_um"]) + bound <= 20
