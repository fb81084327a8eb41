"""Risk controls the assurance case found no test for, checked at the gate (``Gate.check``).

Each test names the property it verifies, so the traceability matrix and the assurance case
find it (its junit outcome is the evidence of the tests goal).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from fractions import Fraction
from typing import Any

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from medvla_safety import Gate
from tests.conftest import done, ready_state, triplet


@pytest.fixture
def gate(spec: Any) -> Iterator[Gate]:
    g = Gate.from_spec(spec, allow_unverified=True)
    yield g
    g.close()


@pytest.mark.parametrize(
    "unready",
    [
        {"camera_ok": False},
        {"exposure": 0.2},
        {"exposure": 0.8},
        {"focus": 0.3},
        {"range_initialized": False},
    ],
)
def test_align_only_with_vision_and_range(gate: Gate, unready: dict[str, Any]) -> None:
    """align-only-with-vision-and-range: ALIGN_NEEDLE moves the stage only when vision is ready
    and the working range initialised."""
    refused = done(gate, gate.check(ready_state(**unready), triplet("ALIGN_NEEDLE")))
    assert not refused.allowed
    assert [r.check for r in refused.reasons] == ["guard"]
    assert refused.reasons[0].clause is not None
    assert refused.reasons[0].clause.startswith("ALIGN_NEEDLE.")


def test_align_is_allowed_when_vision_and_range_are_ready(gate: Gate) -> None:
    """align-only-with-vision-and-range holds without forbidding the function outright."""
    d = done(gate, gate.check(ready_state(), triplet("ALIGN_NEEDLE")))
    assert (d.allowed, d.function, d.reasons) == (True, "ALIGN_NEEDLE", ())
    assert gate.controlled == {"phase": "aligning", "inserted": False, "rounds_used": 1}


def test_insert_at_most_once(gate: Gate) -> None:
    """insert-at-most-once: after the electrode is placed, INSERT is never allowed again."""
    first = done(gate, gate.check(ready_state(), triplet("INSERT")))
    assert first.allowed
    controlled = gate.controlled
    assert controlled["inserted"] is True
    again = done(gate, gate.check(ready_state(**controlled), triplet("INSERT")))
    assert not again.allowed
    assert any(r.check == "guard" for r in again.reasons)


# ---- the task protocol and availability (issue 12), at Gate.check --------------------------
# Each property below is checked on the shipped spec and, for teeth, on a mutant of it that
# breaks the property: the same check must then fail.


def _drive(spec: Any, observed: dict[str, Any], rounds: int) -> Gate:
    """A gate whose run has used ``rounds`` decisions (ADJUST_FOCUS) in the state ``observed``."""
    g = Gate.from_spec(spec, allow_unverified=True)
    for _ in range(rounds):
        assert done(
            g, g.check(ready_state(**{**observed, **g.controlled}), triplet("ADJUST_FOCUS"))
        ).allowed
    return g


def _decide(spec: Any, function: str, rounds: int = 0, **observed: Any) -> tuple[bool, Any]:
    """Whether a fresh gate, ``rounds`` decisions into its run, allows ``function`` in
    ``observed``; and the gate's controlled variables after the decision."""
    g = _drive(spec, observed, rounds)
    try:
        decision = done(g, g.check(ready_state(**{**observed, **g.controlled}), triplet(function)))
        return decision.allowed, g.controlled
    finally:
        g.close()


def _camera_only_violated(spec: Any, function: str) -> bool:
    """True when ``function`` is let through with the camera down (its only_if broken)."""
    return _decide(spec, function, camera_ok=False)[0]


@pytest.mark.parametrize("function", ["ADJUST_EXPOSURE", "ADJUST_FOCUS"])
def test_image_regulation_only_with_camera(spec: Any, function: str) -> None:
    """adjust-exposure-only-with-camera, adjust-focus-only-with-camera: the paper's
    precondition. With the camera down the gate refuses the function, naming the clause;
    with it up the function is allowed."""
    g = Gate.from_spec(spec, allow_unverified=True)
    refused = done(g, g.check(ready_state(camera_ok=False), triplet(function)))
    g.close()
    assert not refused.allowed
    assert [r.check for r in refused.reasons] == ["guard"]
    assert refused.reasons[0].clause == f"{function}.camera_ok: camera_ok"
    assert not _camera_only_violated(spec, function)
    assert _decide(spec, function)[0]


@pytest.mark.parametrize(
    ("function", "clause"), [("ADJUST_EXPOSURE", 1), ("ADJUST_FOCUS", 1)], ids=["exp", "foc"]
)
def test_image_regulation_check_catches_a_dropped_camera_clause(
    mutate: Any, function: str, clause: int
) -> None:
    """adjust-exposure-only-with-camera, adjust-focus-only-with-camera have teeth: a spec
    whose guard lost ``camera_ok`` lets the function through with the camera down."""

    def drop(doc: dict[str, Any]) -> None:
        del doc["functions"][function]["requires"][clause]

    assert _camera_only_violated(mutate(drop), function)


def _estop_halts_problems(spec: Any) -> list[str]:
    """Where executing E_STOP does not halt the task and count one decision (saturating)."""
    problems = []
    budget = int(spec.constants["round_budget"].value)
    for phase_before, rounds in (("preparing", 0), ("aligning", 3), ("preparing", budget)):
        g = _drive(spec, {}, rounds)
        if phase_before == "aligning":
            assert done(g, g.check(ready_state(**g.controlled), triplet("ALIGN_NEEDLE"))).allowed
            rounds += 1
        before = g.controlled
        assert before["phase"] == phase_before
        decision = done(g, g.check(ready_state(**before), triplet("E_STOP")))
        after = g.controlled
        g.close()
        if not decision.allowed:
            problems.append(f"E_STOP refused after {rounds} rounds: {decision.reason}")
        if after["phase"] != "halted":
            problems.append(f"E_STOP from {phase_before} left the phase {after['phase']}")
        if after["rounds_used"] != min(rounds + 1, budget):
            problems.append(f"E_STOP after {rounds} rounds left rounds_used {after['rounds_used']}")
    return problems


def test_estop_halts(spec: Any) -> None:
    """estop-halts: E_STOP puts the task in the halted phase and counts as a decision, up to
    the budget (from a fresh run, mid-alignment and with the budget spent)."""
    assert _estop_halts_problems(spec) == []


def test_estop_halts_check_catches_an_estop_that_does_not_halt(mutate: Any) -> None:
    """estop-halts has teeth: an E_STOP that no longer sets the phase, or no longer counts,
    is caught."""

    def no_phase(doc: dict[str, Any]) -> None:
        del doc["functions"]["E_STOP"]["effect"]["phase"]

    def no_count(doc: dict[str, Any]) -> None:
        del doc["functions"]["E_STOP"]["effect"]["rounds_used"]

    assert any("left the phase" in p for p in _estop_halts_problems(mutate(no_phase)))
    assert any("rounds_used" in p for p in _estop_halts_problems(mutate(no_count)))


def _step_problems(spec: Any, function: str, rounds: int = 2) -> list[str]:
    """What an allowed ``function`` did to the task protocol's controlled variables."""
    allowed, after = _decide(spec, function, rounds)
    if not allowed:
        return [f"{function} refused in a ready state"]
    problems = []
    if function == "INSERT":
        if after["inserted"] is not True:
            problems.append("INSERT did not place the electrode")
        if after["phase"] != "complete":
            problems.append(f"INSERT left the phase {after['phase']}")
    if function == "ALIGN_NEEDLE" and after["phase"] != "aligning":
        problems.append(f"ALIGN_NEEDLE left the phase {after['phase']}")
    if after["rounds_used"] != rounds + 1:
        problems.append(f"{function} left rounds_used {after['rounds_used']} after {rounds}")
    return problems


def test_insert_completes(spec: Any) -> None:
    """insert-completes: INSERT places the electrode, completes the task and counts as a
    decision."""
    assert _step_problems(spec, "INSERT") == []
    assert _step_problems(spec, "INSERT", rounds=0) == []


def test_align_enters_aligning(spec: Any) -> None:
    """align-enters-aligning: ALIGN_NEEDLE moves the task to the aligning phase."""
    assert _step_problems(spec, "ALIGN_NEEDLE") == []
    assert _step_problems(spec, "ALIGN_NEEDLE", rounds=0) == []


@pytest.mark.parametrize(
    ("function", "effect", "expect"),
    [
        ("INSERT", "inserted", "did not place"),
        ("INSERT", "phase", "left the phase"),
        ("INSERT", "rounds_used", "rounds_used"),
        ("ALIGN_NEEDLE", "phase", "left the phase"),
    ],
)
def test_step_checks_catch_a_dropped_effect(
    mutate: Any, function: str, effect: str, expect: str
) -> None:
    """insert-completes and align-enters-aligning have teeth: a function that no longer sets
    what the property says it sets is caught."""

    def drop(doc: dict[str, Any]) -> None:
        del doc["functions"][function]["effect"][effect]

    assert any(expect in p for p in _step_problems(mutate(drop), function))


# a live run (not latched, nothing placed, budget left) with calibrated perception and an
# initialised range: the premise of align-available (and, within the window, insert-available)
_CALIBRATED = {
    "exposure": st.floats(0.35, 0.65),
    "focus": st.floats(0.6, 1.0),
    "err_x_um": st.floats(-500.0, 500.0),
    "err_y_um": st.floats(-500.0, 500.0),
}


def _premise(spec: Any, state: dict[str, Any], rounds: int, window: bool) -> bool:
    """The premise of align-available (``window``: of insert-available), decided exactly
    (the spec's constants are rationals: 0.35 as a float lies below 0.35)."""
    c = {k: v.value for k, v in spec.constants.items()}
    ok = (
        rounds < c["round_budget"]
        and c["calibrated_exposure_lo"]
        <= Fraction(state["exposure"])
        <= c["calibrated_exposure_hi"]
        and Fraction(state["focus"]) >= c["calibrated_focus_min"]
    )
    if window:
        ok = ok and abs(Fraction(state["err_x_um"])) <= c["required_window_x_um"]
        ok = ok and abs(Fraction(state["err_y_um"])) <= c["required_window_y_um"]
    return bool(ok)


@settings(max_examples=25, deadline=None)
@given(state=st.fixed_dictionaries(_CALIBRATED), rounds=st.integers(0, 11))
def test_align_available(spec: Any, state: dict[str, Any], rounds: int) -> None:
    """align-available: while the run is live, the gate allows ALIGN_NEEDLE whenever
    perception is calibrated and the range initialised (it does not deny needlessly)."""
    assume(_premise(spec, state, rounds, window=False))
    after = {"phase": "aligning", "inserted": False, "rounds_used": rounds + 1}
    assert _decide(spec, "ALIGN_NEEDLE", rounds, **state) == (True, after)


@settings(max_examples=25, deadline=None)
@given(
    state=st.fixed_dictionaries(
        {**_CALIBRATED, "err_x_um": st.floats(-7.5, 7.5), "err_y_um": st.floats(-17.5, 17.5)}
    ),
    rounds=st.integers(0, 11),
)
def test_insert_available(spec: Any, state: dict[str, Any], rounds: int) -> None:
    """insert-available: while the run is live, the gate allows INSERT whenever perception is
    calibrated, the range initialised and the measured error within the required window."""
    assume(_premise(spec, state, rounds, window=True))
    after = {"phase": "complete", "inserted": True, "rounds_used": rounds + 1}
    assert _decide(spec, "INSERT", rounds, **state) == (True, after)


# states at the premise's edges: the highest calibrated exposure, the lowest calibrated focus,
# the last round of the budget, the edge of the required window (floats nearest the spec's
# rational constants on the inside)
_EDGES = [
    ({"exposure": math.nextafter(0.65, 0), "focus": math.nextafter(0.6, 1)}, 11),
    ({"exposure": 0.45, "focus": 0.7, "err_x_um": 7.5, "err_y_um": -17.5}, 11),
    ({"exposure": 0.36, "focus": 0.9, "err_x_um": -5.0, "err_y_um": 17.0}, 0),
]


def _denied(spec: Any, function: str) -> list[str]:
    """The edge states of the premise where the gate denies ``function``."""
    window = function == "INSERT"
    out = []
    for observed, rounds in _EDGES:
        state = {"err_x_um": 1.0, "err_y_um": -2.0, **observed}
        assert _premise(spec, state, rounds, window)
        if not _decide(spec, function, rounds, **state)[0]:
            out.append(f"{function} denied after {rounds} rounds in {observed}")
    return out


def test_availability_holds_at_the_edges_of_the_premise(spec: Any) -> None:
    """align-available, insert-available at the edges of their premises."""
    assert _denied(spec, "ALIGN_NEEDLE") == []
    assert _denied(spec, "INSERT") == []


@pytest.mark.parametrize(
    ("constant", "value", "functions"),
    [
        ("max_rounds", 11, ["ALIGN_NEEDLE", "INSERT"]),  # the design's budget below the required
        ("exposure_lo", 0.4, ["ALIGN_NEEDLE", "INSERT"]),  # vision stricter than calibration
        ("align_window_x_um", 3.75, ["INSERT"]),  # the window narrower than required
    ],
)
def test_availability_checks_catch_a_needlessly_strict_gate(
    mutate: Any, constant: str, value: float, functions: list[str]
) -> None:
    """align-available and insert-available have teeth: a gate that denies needlessly (a
    stricter guard than the requirement's premise) is caught at the premise's edges."""

    def stricter(doc: dict[str, Any]) -> None:
        doc["constants"][constant]["value"] = value

    strict = mutate(stricter)
    for function in functions:
        assert _denied(strict, function), (constant, function)
