"""A state is judged only when it was measured after the last executed function finished.

Issue 21 item 3: the gate allowed REINITIALIZE_RANGE at t = 1000 (the stage homes, so any
earlier alignment is void) and then INSERT at t = 1001 on a state measured at t = 999.9: its age
(1.1 s <= 3 s) was all it checked. Now the state must also be measured at or after the decision
+ the function's declared duration + the clock skew, or after the completion the plant reports
(``Gate.completed``).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from medvla_safety.errors import GateConfigError
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.spec import Spec
from tests.conftest import ready_state, triplet


class Clock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def gate_at(spec: Spec, t: float) -> tuple[Gate, Clock]:
    clock = Clock(t)
    return Gate.from_spec(spec, allow_unverified=True, clock=clock), clock


def test_a_state_measured_before_an_allowed_action_is_rejected(spec: Spec) -> None:
    gate, clock = gate_at(spec, 1000.0)
    assert gate.check(ready_state(timestamp=999.9), triplet("REINITIALIZE_RANGE")).allowed
    clock.t = 1001.0
    # the alignment measured at 999.9 was void once the stage homed at 1000
    d = gate.check(ready_state(**gate.controlled, timestamp=999.9), triplet("INSERT"))
    assert not d.allowed
    assert [(r.check, r.code) for r in d.reasons] == [("state", "before-last-action")]
    msg = d.reasons[0].message
    assert "measured at 999.9, before REINITIALIZE_RANGE (allowed at 1000.0)" in msg
    assert "+ the clock skew 0.1 s" in msg
    assert d.halt and gate.latched  # a rejection like any other: halted, latched


def test_the_rule_is_the_decision_plus_the_clock_skew_exactly(spec: Spec) -> None:
    gate, clock = gate_at(spec, 1000.0)
    assert gate.check(ready_state(timestamp=999.9), triplet("REINITIALIZE_RANGE")).allowed
    clock.t = 1000.2
    early = ready_state(**gate.controlled, timestamp=math.nextafter(1000.1, 0.0))
    assert gate.allowed(early) == frozenset()  # F(s) is empty for such a state too
    assert gate.evaluate(early, triplet("INSERT")).allowed  # what-if: no run is tracked
    # 1000.0 + 0.1 in exact arithmetic is above the float 1000.1: the next float passes
    at = ready_state(**gate.controlled, timestamp=math.nextafter(1000.1, 2000.0))
    assert gate.check(at, triplet("INSERT")).allowed


def test_a_declared_duration_is_waited_for(mutate: Any) -> None:
    def slow_align(doc: dict[str, Any]) -> None:
        doc["time"]["duration_s"]["ALIGN_NEEDLE"] = 2

    gate, clock = gate_at(mutate(slow_align), 1000.0)
    assert gate.check(ready_state(timestamp=1000.0), triplet("ALIGN_NEEDLE")).allowed
    clock.t = 1002.5
    during = gate.check(ready_state(**gate.controlled, timestamp=1002.0), triplet("INSERT"))
    assert during.reasons[0].code == "before-last-action"
    assert "its duration 2.0 s" in during.reasons[0].message


def test_after_the_duration_and_skew_the_state_is_judged(mutate: Any) -> None:
    def slow_align(doc: dict[str, Any]) -> None:
        doc["time"]["duration_s"]["ALIGN_NEEDLE"] = 2

    gate, clock = gate_at(mutate(slow_align), 1000.0)
    assert gate.check(ready_state(timestamp=1000.0), triplet("ALIGN_NEEDLE")).allowed
    clock.t = 1002.5
    d = gate.check(ready_state(**gate.controlled, timestamp=1002.125), triplet("INSERT"))
    assert d.allowed, d.reasons


def test_a_completion_the_plant_reports_replaces_the_declared_rule(spec: Spec) -> None:
    gate, clock = gate_at(spec, 1000.0)
    assert gate.check(ready_state(timestamp=1000.0), triplet("ALIGN_NEEDLE")).allowed
    gate.completed("ALIGN_NEEDLE", at=1000.03)
    clock.t = 1000.05
    before = ready_state(**gate.controlled, timestamp=1000.02)
    assert gate.allowed(before) == frozenset()
    after = ready_state(**gate.controlled, timestamp=1000.03)
    assert "INSERT" in gate.allowed(after)
    d = gate.check(before, triplet("INSERT"))
    assert d.reasons[0].code == "before-last-action"
    assert "its completion reported at 1000.03" in d.reasons[0].message


def test_a_reported_completion_lets_the_next_state_through(spec: Spec) -> None:
    gate, clock = gate_at(spec, 1000.0)
    assert gate.check(ready_state(timestamp=1000.0), triplet("ALIGN_NEEDLE")).allowed
    gate.completed("ALIGN_NEEDLE", at=1000.03)
    clock.t = 1000.05
    assert gate.check(ready_state(**gate.controlled, timestamp=1000.03), triplet("INSERT")).allowed


@pytest.mark.parametrize(
    ("function", "at", "message"),
    [
        ("INSERT", 1000.5, "the last function the gate executed is 'ALIGN_NEEDLE'"),
        ("ALIGN_NEEDLE", 999.8, "before its decision at 1000.0"),
        ("ALIGN_NEEDLE", math.nan, "finite number"),
        ("ALIGN_NEEDLE", "1000.5", "finite number"),
    ],
)
def test_a_bad_completion_report_is_a_config_error(
    spec: Spec, function: str, at: Any, message: str
) -> None:
    gate, _ = gate_at(spec, 1000.0)
    assert gate.check(ready_state(timestamp=1000.0), triplet("ALIGN_NEEDLE")).allowed
    with pytest.raises(GateConfigError, match=message):
        gate.completed(function, at=at)


def test_a_completion_before_anything_ran_is_a_config_error(spec: Spec) -> None:
    gate, _ = gate_at(spec, 1000.0)
    with pytest.raises(GateConfigError, match="executed nothing"):
        gate.completed("INSERT", at=1000.0)


def test_the_halt_the_protocol_ran_counts_as_executed(spec: Spec) -> None:
    gate, clock = gate_at(spec, 1000.0)
    refused = gate.check(ready_state(timestamp=1000.0, err_x_um=400.0), triplet("INSERT"))
    assert not refused.allowed and refused.halt  # E_STOP executed by the halt protocol
    gate.reset(operator="op", reason="checked")  # a reset keeps the rule for E_STOP
    clock.t = 1000.5
    d = gate.check(ready_state(timestamp=1000.0, **gate.controlled), triplet("ADJUST_FOCUS"))
    assert d.reasons[0].code == "before-last-action" and "before E_STOP" in d.reasons[0].message


def test_a_restart_starts_a_run_with_no_action_in_progress(spec: Spec) -> None:
    gate, _ = gate_at(spec, 1000.0)
    assert gate.check(ready_state(timestamp=1000.0), triplet("ALIGN_NEEDLE")).allowed
    gate.restart(operator="op", reason="next patient")
    assert gate.check(ready_state(timestamp=1000.0), triplet("ALIGN_NEEDLE")).allowed


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    decided=st.one_of(
        st.floats(-1e6, 1e6, allow_nan=False), st.floats(1e9, 2e9), st.floats(1e-300, 1e-3)
    ),
    steps=st.integers(-3, 3),
    spread=st.floats(-0.3, 0.3),
    exact_boundary=st.booleans(),
)
def test_the_rule_holds_exactly_at_every_decision_time(
    spec: Spec, decided: float, steps: int, spread: float, exact_boundary: bool
) -> None:
    """Gate.check lets a state through exactly when ts >= decision + skew, in exact arithmetic.

    Around the float nearest decision + 0.1 (the skew), a few floats either way, and anywhere
    in a window: the fast difference test and the exact one must agree with Fraction.
    """
    gate, clock = gate_at(spec, decided)
    assert gate.check(ready_state(timestamp=decided), triplet("REINITIALIZE_RANGE")).allowed
    if exact_boundary:
        ts = decided + 0.1
        for _ in range(abs(steps)):
            ts = math.nextafter(ts, math.inf if steps > 0 else -math.inf)
    else:
        ts = decided + 0.1 + spread
    clock.t = max(ts, decided) + 0.5  # fresh: half a second old at most
    d = gate.check(ready_state(**gate.controlled, timestamp=ts), triplet("INSERT"))
    after = Fraction(ts) >= Fraction(decided) + Fraction(1, 10)
    assert d.allowed == after, (decided, ts, d.reasons)
    if not after:
        assert d.reasons[0].code == "before-last-action"
