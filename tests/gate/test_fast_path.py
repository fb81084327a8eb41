"""The gate's fast paths decide exactly as the full checks do.

The rule that a state follows the last executed function is judged on two floats bracketing
the exact ready time (exact arithmetic only between them); a plain, valid, fresh ``dict`` is
copied and checked in one pass (anything else takes the full validation). These tests hold
both to the exact rule and to the full validation, and compare whole runs of decisions made
on plain dicts (fast path) with the same states behind a read-only mapping (full path).
"""

from __future__ import annotations

import math
import time
import types
from fractions import Fraction
from typing import Any
from unittest import mock

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from medvla_safety.runtime.expr.compile import float_above, float_below
from medvla_safety.runtime.expr.text import show_value
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.gate import decide as decide_module
from medvla_safety.runtime.gate.decision import Check, Decision, Reason, make_decision
from medvla_safety.runtime.gate.explain import GuardExplainer
from medvla_safety.runtime.gate.fast import fast_snapshot
from medvla_safety.runtime.gate.monitor import Controlled
from medvla_safety.runtime.gate.ready import ReadyRule
from medvla_safety.runtime.spec import Spec
from tests.conftest import ready_state, triplet

FINITE = st.floats(allow_nan=False, allow_infinity=False)


def _around(q: Fraction) -> list[float]:
    """Floats on and next to the exact value ``q``."""
    lo, hi = float_below(q), float_above(q)
    out = {lo, hi, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf)}
    return sorted(x for x in out if math.isfinite(x))


@settings(max_examples=300, deadline=None)
@given(now=FINITE, function=st.sampled_from(["INSERT", "ALIGN_NEEDLE", "E_STOP"]))
def test_the_ready_rule_is_exact_at_every_magnitude(spec: Spec, now: float, function: str) -> None:
    rule = ReadyRule(spec)
    rule.executed(function, now, -math.inf)
    assert spec.timing is not None
    ready = Fraction(now) + spec.timing.duration_s.get(function, 0) + spec.timing.max_clock_skew_s
    for ts in [*_around(ready), now, math.nextafter(now, math.inf)]:
        if not math.isfinite(ts):
            continue  # a state's timestamp is finite (the validator rejects any other)
        follows = Fraction(ts) >= ready
        found = rule.before(ts)
        assert (found is None) == follows, (now, ts)
        if found is not None:
            assert found.code == "before-last-action"
            assert f"after {float(ready)!r}" in found.message


@settings(max_examples=100, deadline=None)
@given(at=FINITE)
def test_a_reported_completion_is_exact_too(spec: Spec, at: float) -> None:
    rule = ReadyRule(spec)
    rule.executed("ALIGN_NEEDLE", -1e300, -math.inf)
    assert rule.last is not None
    rule.completed(rule.last, at)
    for ts in (math.nextafter(at, -math.inf), at, math.nextafter(at, math.inf)):
        assert (rule.before(ts) is None) == (ts >= at)


class _Key(str):
    """A str subclass key: equal to the field's name, but not exactly str."""


def _broken(state: dict[str, Any], how: int, name: str, now: float) -> Any:
    s = dict(state)
    if name not in s or any(type(k) is not str for k in s):
        return s  # broken already in its keys: leave it so
    value = s[name]
    if how == 0:
        s[name] = math.nan
    elif how == 1:
        s[name] = math.inf
    elif how == 2:
        s[name] = np.float64(0.5) if isinstance(value, float) else np.bool_(True)
    elif how == 3:
        s[_Key(name)] = s.pop(name)
    elif how == 4:
        s.pop(name)
    elif how == 5:
        s["unexpected"] = 1
    elif how == 6:
        s[name] = str(value)
    elif how == 7:
        s[name] = True if not isinstance(value, bool) else 1
    elif how == 8:
        s["timestamp"] = now - 3.0  # exactly the age limit (not stale yet)
    elif how == 9:
        s["timestamp"] = math.nextafter(now + 0.1, math.inf)  # just past the clock skew
    elif how == 10 and type(s.get("timestamp")) is float and math.isfinite(s["timestamp"]):
        s["timestamp"] = int(s["timestamp"])
    elif how == 11:
        s[name] = 10**400 if isinstance(value, int | float) else value
    return s


STATE_FIELDS = sorted(ready_state())


@settings(max_examples=300, deadline=None)
@given(
    how=st.lists(st.integers(0, 12), max_size=2),
    names=st.lists(st.sampled_from(STATE_FIELDS), min_size=2, max_size=2),
)
@example(how=[4, 10], names=["timestamp", "camera_ok"])  # the timestamp gone, then retyped
def test_the_fast_snapshot_accepts_only_what_the_full_validation_accepts(
    spec: Spec, how: list[int], names: list[str]
) -> None:
    gate = Gate.from_spec(spec, allow_unverified=True, clock=lambda: 1000.0)
    validator = gate._rt.validator
    fast = fast_snapshot(validator)
    state: Any = ready_state(timestamp=999.5)
    assert fast(state, 1000.0) == state  # the plain valid state takes the fast path
    for h, name in zip(how, names, strict=False):
        state = _broken(state, h, name, 1000.0)
    got = fast(state, 1000.0)
    copy, shape = validator.snapshot(state)
    try:
        full = shape or (validator.check(copy, 1000.0) if copy is not None else None)
    except OverflowError:  # a 10**400 timestamp: the gate rejects it as an internal error
        full = "raised"
    if got is not None:
        assert full is None and copy == got
        assert [type(v) for v in got.values()] == [type(v) for v in copy.values()]
        assert all(type(k) is str for k in got)


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.integers(0, 12),
            st.sampled_from(STATE_FIELDS),
            st.sampled_from(["INSERT", "ALIGN_NEEDLE", "ADJUST_FOCUS", "E_STOP"]),
            st.sampled_from([-0.2, 0.0, 0.05, 0.1, 0.2, 2.9]),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_plain_dicts_and_mapping_views_get_the_same_decisions(
    spec: Spec, steps: list[tuple[int, str, str, float]]
) -> None:
    clocks = [1000.0, 1000.0]

    def clock_of(i: int) -> Any:
        return lambda: clocks[i]

    fast_gate = Gate.from_spec(spec, allow_unverified=True, clock=clock_of(0))
    full_gate = Gate.from_spec(spec, allow_unverified=True, clock=clock_of(1))
    t = 1000.0
    for how, name, function, lag in steps:
        t += 0.25
        clocks[0] = clocks[1] = t
        states = []
        for gate in (fast_gate, full_gate):
            base = ready_state(**gate.controlled, timestamp=t - lag)
            states.append(_broken(base, how, name, t))
        assert states[0].keys() == states[1].keys() or how == 3
        a = fast_gate.check(states[0], triplet(function))
        b = full_gate.check(types.MappingProxyType(states[1]), triplet(function))
        assert (a.allowed, a.function, a.reasons, a.notes) == (
            b.allowed,
            b.function,
            b.reasons,
            b.notes,
        )
        assert [h.step for h in a.halt] == [h.step for h in b.halt]
        assert fast_gate.controlled == full_gate.controlled
        if fast_gate.latched:
            assert full_gate.latched
            fast_gate.reset(operator="op", reason="test")
            full_gate.reset(operator="op", reason="test")


def test_make_decision_is_the_constructor(spec: Spec) -> None:
    fields = (False, "INSERT", (), 7, spec.ref, "c" * 64, (), 12.5, ())
    made = make_decision(*fields)
    built = Decision(
        allowed=False,
        function="INSERT",
        reasons=(),
        sequence=7,
        spec=spec.ref,
        certificate_sha256="c" * 64,
        halt=(),
        time=12.5,
        notes=(),
    )
    assert made == built and hash(made) == hash(built) and repr(made) == repr(built)


CONTROLLED_VALUES = st.one_of(
    st.booleans(),
    st.integers(-2, 14),
    st.floats(-2.0, 14.0),
    st.just(math.nan),
    st.sampled_from(["preparing", "aligning", "complete", "halted"]),
)


@settings(max_examples=200, deadline=None)
@given(
    label=st.sampled_from(
        ["INSERT", "ALIGN_NEEDLE", "ADJUST_FOCUS", "E_STOP", "RESTART_CAMERA", "operator:reset"]
    ),
    controlled=st.fixed_dictionaries(
        {
            "phase": CONTROLLED_VALUES,
            "inserted": CONTROLLED_VALUES,
            "rounds_used": CONTROLLED_VALUES,
        }
    ),
)
def test_an_action_applied_in_one_step_is_its_effects_applied_one_by_one(
    spec: Spec, label: str, controlled: dict[str, Any]
) -> None:
    run = Controlled(spec)
    fx = run.effects[label]
    state = ready_state(timestamp=5.0)
    values = {**run.values, **controlled}
    try:
        new = fx.values(state, values)
    except Exception:
        with pytest.raises(Exception):  # noqa: B017 - the same failure, nothing written
            fx.apply(state, dict(values))
        return
    expected = dict(values)
    for i, name in fx.controlled:
        expected[name] = new[i]
    mid = state.copy()
    mid.update(zip(fx.names, new, strict=True))
    got_values = dict(values)
    got = fx.apply(state, got_values)
    assert got == mid and [type(v) for v in got.values()] == [type(v) for v in mid.values()]
    assert got_values == expected
    assert [type(v) for v in got_values.values()] == [type(v) for v in expected.values()]


@settings(max_examples=300, deadline=None)
@given(
    gate_values=st.fixed_dictionaries(
        {
            "phase": CONTROLLED_VALUES,
            "inserted": CONTROLLED_VALUES,
            "rounds_used": CONTROLLED_VALUES,
        }
    ),
    claimed=st.fixed_dictionaries(
        {
            "phase": CONTROLLED_VALUES,
            "inserted": CONTROLLED_VALUES,
            "rounds_used": CONTROLLED_VALUES,
        }
    ),
    copy_some=st.lists(st.sampled_from(["phase", "inserted", "rounds_used"])),
)
def test_the_one_pass_comparison_of_controlled_values_agrees_with_the_loop(
    spec: Spec, gate_values: dict[str, Any], claimed: dict[str, Any], copy_some: list[str]
) -> None:
    fast, slow = Controlled(spec), Controlled(spec)
    slow.same = lambda s, v: False  # every comparison name by name
    for run in (fast, slow):
        run.values = dict(gate_values)
    state = ready_state(**{**claimed, **{n: gate_values[n] for n in copy_some}})
    assert fast.compare(state) == slow.compare(state)


def _reference_reasons(explainer: Any, function: str, state: Any) -> tuple[Reason, ...]:
    """GuardExplainer.reasons as written before its messages were generated."""
    out = []
    for c in explainer.tables[function]:
        if not c.holds(state):
            shown = ", ".join(f"{k} = {show_value(state[k])}" for k in c.variables if k in state)
            out.append(
                Reason(
                    Check.GUARD,
                    "precondition-false",
                    f"{function} requires {c.condition}" + (f" ({shown})" if shown else ""),
                    f"{c.label}: {c.condition}",
                )
            )
    return tuple(out) or (
        Reason(Check.GUARD, "precondition-false", f"{function}'s guard is false"),
    )


# up to four fields changed to values of any kind (some invalid)
CHANGES = st.dictionaries(
    st.sampled_from(STATE_FIELDS),
    st.booleans() | st.floats(-50, 50) | st.integers(0, 14) | st.sampled_from(["aligning"]),
    max_size=4,
)


@settings(max_examples=200, deadline=None)
@given(
    changes=CHANGES,
    drop=st.lists(st.sampled_from(["err_x_um", "exposure", "camera_ok"]), max_size=1),
    view=st.booleans(),
    function=st.sampled_from(["INSERT", "ALIGN_NEEDLE", "ADJUST_FOCUS", "RESTART_CAMERA"]),
)
def test_the_reasons_for_a_false_guard_are_the_ones_written_by_hand(
    spec: Spec, changes: dict[str, Any], drop: list[str], view: bool, function: str
) -> None:
    explainer = GuardExplainer(spec)
    state: Any = ready_state(**changes)
    for name in drop:
        state.pop(name)
    if view:
        state = types.MappingProxyType(state)
    try:
        expected = _reference_reasons(explainer, function, state)
    except (KeyError, TypeError):  # a guard that cannot read a dropped variable
        return
    assert explainer.reasons(function, state) == expected
    assert [type(r) for r in explainer.reasons(function, state)] == [Reason] * len(expected)
    assert explainer.reasons(function, state, all_reasons=False) == expected[:1]


@settings(max_examples=200, deadline=None)
@given(
    changes=CHANGES,
    function=st.sampled_from(["INSERT", "ALIGN_NEEDLE", "ADJUST_FOCUS", "E_STOP", "BOGUS"]),
)
def test_evaluate_without_values_judges_the_same_and_names_the_same_clause(
    spec: Spec, changes: dict[str, Any], function: str
) -> None:
    """``Gate.evaluate(values=False)`` (the fuzzer's) differs only in the message's values."""
    now = time.time()  # one reading: a stale state's message names its age
    gate = Gate.from_spec(spec, allow_unverified=True, clock=lambda: now)
    state = ready_state(**{"timestamp": now, **changes})
    full = gate.evaluate(state, triplet(function), all_reasons=False)
    brief = gate.evaluate(state, triplet(function), all_reasons=False, values=False)
    assert (brief.allowed, brief.function) == (full.allowed, full.function)
    assert [(r.check, r.code, r.clause) for r in brief.reasons] == [
        (r.check, r.code, r.clause) for r in full.reasons
    ]
    for b, f in zip(brief.reasons, full.reasons, strict=True):
        if b.check == "guard":  # what the conjunct requires, without the values it read
            assert b.message == f"{function} requires {b.clause.split(': ', 1)[1]}"
            assert f.message.startswith(b.message)
        else:
            assert b.message == f.message


NEAR = st.floats(-4.0, 4.0) | st.sampled_from([0.0, 0.1, 0.25, 1e-300, 5e-324, 2.0, 0.35])


@settings(max_examples=400, deadline=None)
@given(x=NEAR, y=NEAR, bound=st.sampled_from([Fraction(1, 10), Fraction(1, 4), Fraction(2), 0]))
def test_the_drift_fast_path_accepts_only_drifts_within_the_exact_bound(
    x: float, y: float, bound: Fraction
) -> None:
    k = math.nextafter(float_below(Fraction(bound)), -math.inf)
    for a, b in ((x, y), (x, math.nextafter(x, math.inf) if math.isfinite(x) else x)):
        if abs(a - b) <= k:
            assert abs(Fraction(a) - Fraction(b)) <= bound, (a, b, bound)


@settings(max_examples=300, deadline=None)
@given(
    before=st.floats(0.0, 1.0),
    drift=st.sampled_from([0.0, 0.05, 0.1, 0.2, 0.25, 0.3, 1.0]),
    sign=st.sampled_from([1, -1]),
    ulps=st.integers(-3, 3),
)
def test_the_monitored_drift_rules_decide_as_their_exact_code(
    spec: Spec, before: float, drift: float, sign: int, ulps: int
) -> None:
    """Each transition rule against its exact code alone, at and around the drift bounds."""
    from medvla_safety.runtime.gate.monitor import Monitor

    monitor = Monitor(spec)
    nxt = before + sign * drift
    for _ in range(abs(ulps)):
        nxt = math.nextafter(nxt, math.inf if ulps > 0 else -math.inf)
    for rule in monitor.transition_rules:
        exact = monitor._cg.build(monitor._cg.pred(spec_rule(spec, rule.id).expr), "exact")
        for var in ("exposure", "focus"):
            s = ready_state(**{var: nxt})
            m = ready_state(**{var: before})
            assert rule.holds(s, m) == exact(s, m), (rule.id, var, nxt, before)


def spec_rule(spec: Spec, rule_id: str) -> Any:
    return next(r for r in spec.environment if f"env:{r.id}" == rule_id)


FUNCTIONS = ["INSERT", "ALIGN_NEEDLE", "ADJUST_FOCUS", "ADJUST_EXPOSURE", "E_STOP", "NOPE"]
# values a plant or a confused caller may report: in and out of the guards, the drift
# bounds, the domains, and the gate's own controlled values
CHANGE = st.sampled_from(
    [
        ("exposure", 0.3),
        ("exposure", 0.64),
        ("focus", 0.55),
        ("focus", 0.95),
        ("err_x_um", 7.5),
        ("err_x_um", 7.6),
        ("err_y_um", -30.0),
        ("camera_ok", False),
        ("range_initialized", False),
        ("estop_latched", True),
        ("rounds_used", 1),
        ("rounds_used", 3),
        ("inserted", True),
        ("phase", "aligning"),
        ("phase", "done"),
        ("rounds_used", 1.0),
        ("timestamp", None),
    ]
)


@settings(max_examples=150, deadline=None)
@given(
    steps=st.lists(
        st.tuples(st.sampled_from(FUNCTIONS), st.lists(CHANGE, max_size=2), st.booleans()),
        min_size=1,
        max_size=10,
    )
)
def test_the_fused_step_decides_as_the_full_path(
    spec: Spec, steps: list[tuple[str, list[tuple[str, Any]], bool]]
) -> None:
    """A remembered proposal on a plain dict takes one generated step (``FastSteps``).

    The same run on a gate that sees each state through a mapping view (the full path) gets
    the same decisions, reasons, halts, controlled values and latch, for ``check`` and for
    ``evaluate``, with the controlled values the gate's or not, rules kept or broken.
    """
    clocks = [1000.0]
    fast = Gate.from_spec(spec, allow_unverified=True, clock=lambda: clocks[0])
    full = Gate.from_spec(spec, allow_unverified=True, clock=lambda: clocks[0])
    for function in FUNCTIONS:  # every proposal remembered: each check takes the step
        fast.evaluate(ready_state(timestamp=1000.0), triplet(function))
    decided = {fast: 0, full: 0}
    with _counting(decided):
        _run_both(fast, full, steps, clocks)
    assert decided[full] == 0  # a mapping view never takes the step


def _run_both(
    fast: Gate,
    full: Gate,
    steps: list[tuple[str, list[tuple[str, Any]], bool]],
    clocks: list[float],
) -> None:
    for function, changes, completed in steps:
        clocks[0] += 0.25
        now = clocks[0]
        assert fast.controlled == full.controlled
        state = ready_state(**fast.controlled, timestamp=now - 0.05)
        for name, value in changes:
            state[name] = now - 0.9 if name == "timestamp" else value  # before the last action
        what_if = (
            fast.evaluate(state, triplet(function)),
            full.evaluate(types.MappingProxyType(state), triplet(function)),
        )
        assert what_if[0] == what_if[1]._replace(time=what_if[0].time)
        a = fast.check(dict(state), triplet(function))
        b = full.check(types.MappingProxyType(state), triplet(function))
        assert a == b
        assert (fast.controlled, fast.latched) == (full.controlled, full.latched)
        if a.allowed and completed and a.function is not None:
            for gate in (fast, full):
                gate.completed(a.function, at=now + 0.01)
        if fast.latched:
            for gate in (fast, full):
                gate.reset(operator="op", reason="test")


def _counting(counts: dict[Gate, int]) -> Any:
    """Count, per gate, the decisions the fused step made (``decide.fast_verdict``)."""
    inner = decide_module.fast_verdict

    def fast(gate: Gate, *args: Any) -> Any:
        verdict = inner(gate, *args)
        counts[gate] += verdict is not None
        return verdict

    return mock.patch.object(decide_module, "fast_verdict", fast)


def test_a_remembered_proposal_takes_the_fused_step(spec: Spec) -> None:
    """The step decides the common case (allowed, and guard false), in a run and what-if."""
    gate = Gate.from_spec(spec, allow_unverified=True, clock=lambda: 1000.0)
    decided = {gate: 0}
    with _counting(decided):
        _common_cases(gate, decided)
    assert set(gate._rt.steps.by_key) == {"what-if", "start"}


def _common_cases(gate: Gate, decided: dict[Gate, int]) -> None:
    state = ready_state(timestamp=999.9)
    assert gate.evaluate(state, triplet("INSERT")).allowed  # parsed: now remembered
    assert decided[gate] == 0
    assert gate.evaluate(state, triplet("INSERT")).allowed
    off = gate.evaluate({**state, "err_x_um": 9.0}, triplet("INSERT"))
    assert not off.allowed and [r.code for r in off.reasons] == ["precondition-false"]
    assert decided[gate] == 2
    assert gate.check(state, triplet("INSERT")).allowed  # the run's first decision
    assert decided[gate] == 3 and gate.controlled["inserted"] is True
