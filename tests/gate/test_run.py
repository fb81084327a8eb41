"""The gate's own run at ``Gate.check``: controlled variables, pending values, monitored rules.

Each test pins a behaviour a surviving mutant of ``gate/monitor.py`` or ``Gate._finish``
changed without a test noticing (benchmarks/mutation_kernel.py, issue 14). Nondeterministic
effects on controlled variables cannot be written in a spec file (the loader refuses them), so
the specs that have them are built by replacing a loaded function's effects.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.runtime.expr.nodes import Expr
from medvla_safety.runtime.gate.monitor import Monitor
from medvla_safety.runtime.spec import Spec, load_spec
from medvla_safety.runtime.spec.compiled import Effect
from tests.audit.workload import QuietHooks
from tests.conftest import done, ready_state, tiny_spec, triplet

NOW = 100.0


def _gate(spec: Spec) -> Gate:
    from medvla_safety.runtime.gate import quiet_gate_log

    with quiet_gate_log():
        return Gate.from_spec(spec, allow_unverified=True, hooks=QuietHooks(), clock=lambda: NOW)


def _expr(spec: Spec, function: str) -> Expr:
    """The (typed) expression of ``function``'s first effect."""
    return spec.functions[function].effects[0].exprs[0]


def _nondet(spec: Spec, function: str, effect: Effect) -> Spec:
    """``spec`` with ``function``'s effects replaced by ``effect`` (the loader refuses it)."""
    spec.functions[function] = dataclasses.replace(spec.functions[function], effects=(effect,))
    return spec


def pick_spec(**extra_functions: Any) -> Spec:
    """PICK sets ``mode`` to 'b' or 'c' (one_of), STOP (the halt) sets ``stopped``."""
    doc = tiny_spec(
        "run",
        {
            "x": {"type": "real", "range": [0.0, 1.0]},
            "n": {"type": "int", "range": [0, 20]},
            "mode": {
                "type": "enum",
                "kind": "controlled",
                "values": ["a", "b", "c"],
                "initial": "a",
            },
            "count": {"type": "int", "kind": "controlled", "range": [0, 30], "initial": 0},
            "stopped": {"type": "bool", "kind": "controlled", "initial": False},
        },
        {
            "PICK": {"requires": "not stopped", "effect": {"mode": "'b'"}},
            "SET_C": {"requires": "not stopped", "effect": {"mode": "'c'"}},
            "COUNT": {"requires": "not stopped", "effect": {"count": "n"}},
            "STOP": {"requires": "true", "effect": {"stopped": "true"}},
            **extra_functions,
        },
        halt="STOP",
        goal="PICK",
    )
    spec = load_spec(doc)
    options = (_expr(spec, "PICK"), _expr(spec, "SET_C"))
    return _nondet(spec, "PICK", Effect("mode", "one_of", options, "one_of: ['b', 'c']"))


def state(**changes: Any) -> dict[str, Any]:
    base: dict[str, Any] = {"x": 0.5, "n": 3, "mode": "a", "count": 0, "stopped": False}
    return {**base, "timestamp": NOW, **changes}


def codes(gate: Gate, st: dict[str, Any], function: str) -> list[str]:
    return [r.code for r in gate.check(st, triplet(function)).reasons]


def test_a_one_of_effect_leaves_the_variable_pending_then_adopts_it() -> None:
    gate = _gate(pick_spec())
    assert gate.controlled == {"mode": "a", "count": 0, "stopped": False}
    assert codes(gate, state(), "PICK") == []
    assert "mode" not in gate.controlled  # pending: the next state says which option came
    assert codes(gate, state(mode="a"), "COUNT") == ["controlled-mismatch"]
    gate = _gate(pick_spec())
    assert codes(gate, state(), "PICK") == []
    assert codes(gate, state(mode="c"), "COUNT") == []
    assert gate.controlled == {"mode": "c", "count": 3, "stopped": False}  # adopted
    assert codes(gate, state(mode="b", count=3), "COUNT") == ["controlled-mismatch"]


def test_a_between_effect_is_evaluated_in_the_state_it_was_decided_in() -> None:
    spec = pick_spec()
    # COUNT's effect becomes count: between(n, n): exactly the n of the decision's state
    n = _expr(spec, "COUNT")
    spec = _nondet(spec, "COUNT", Effect("count", "between", (n, n), "between: [n, n]"))
    gate = _gate(spec)
    assert codes(gate, state(n=7), "COUNT") == []
    # the next state's n moved (an observed variable); count must be the old n, 7
    assert codes(gate, state(n=12, count=12), "SET_C") == ["controlled-mismatch"]
    gate = _gate(spec)
    assert codes(gate, state(n=7), "COUNT") == []
    assert codes(gate, state(n=12, count=7), "SET_C") == []
    assert gate.controlled["count"] == 7 and gate.controlled["mode"] == "c"


def test_an_any_effect_takes_any_value_of_the_domain() -> None:
    spec = _nondet(pick_spec(), "COUNT", Effect("count", "any", (), "any"))
    gate = _gate(spec)
    assert codes(gate, state(), "COUNT") == []
    assert codes(gate, state(count=29), "SET_C") == []
    assert gate.controlled["count"] == 29
    gate = _gate(spec)
    assert codes(gate, state(), "COUNT") == []
    assert codes(gate, state(count=31), "SET_C") == ["out-of-domain"]  # the domain still holds


def test_a_halt_in_an_invalid_state_keeps_a_pending_variable_pending() -> None:
    """A halt in an invalid state used to drop a pending variable: the next check raised."""
    gate = _gate(pick_spec())
    assert codes(gate, state(), "PICK") == []
    assert codes(gate, state(x=5.0, mode="b"), "PICK") == ["out-of-domain"]  # halts, latches
    assert gate.latched and gate.controlled == {"count": 0, "stopped": True}
    d = gate.check(state(mode="b", stopped=True), triplet("STOP"))
    assert d.allowed and d.reasons == () and d.notes == ()
    assert gate.controlled == {"mode": "b", "count": 0, "stopped": True}
    gate = _gate(pick_spec())
    assert codes(gate, state(), "PICK") == []
    assert codes(gate, state(x=5.0), "PICK") == ["out-of-domain"]
    d = gate.check(state(mode="a", stopped=True), triplet("STOP"))
    assert d.allowed and [r.code for r in d.notes] == ["controlled-mismatch"]


def test_an_effect_that_reads_an_invalid_state_loses_the_run_until_restart() -> None:
    # STOP copies the observed n into count: a halt in an invalid state cannot compute it
    spec = pick_spec()
    n = _expr(spec, "COUNT")
    stop = spec.functions["STOP"]
    spec.functions["STOP"] = dataclasses.replace(
        stop, effects=(*stop.effects, Effect("count", "set", (n,), "n"))
    )
    gate = _gate(spec)
    assert codes(gate, state(x=5.0), "COUNT") == ["out-of-domain"]
    assert codes(gate, state(stopped=True), "STOP") == []
    d = gate.check(state(stopped=True), triplet("STOP"))
    assert [r.code for r in d.notes] == ["controlled-unknown"]
    gate.reset(operator="op", reason="checked")
    assert codes(gate, state(stopped=True), "SET_C") == ["controlled-unknown"]
    gate.restart(operator="op", reason="a new run")
    assert codes(gate, state(), "COUNT") == [] and gate.controlled["count"] == 3


# ---- the monitored transition rules -------------------------------------------------------
def drift_spec(rule: str) -> Spec:
    doc = tiny_spec(
        "drift",
        {
            "x": {"type": "real", "range": [0.0, 1.0]},
            "y": {"type": "real", "range": [0.0, 1.0]},
            "stopped": {"type": "bool", "kind": "controlled", "initial": False},
        },
        {"MOVE": {"requires": "not stopped"}, "STOP": {"requires": "true"}},
        halt="STOP",
        goal="MOVE",
    )
    doc["environment"] = [{"id": "rule", "description": "a rule", "rule": rule}]
    return load_spec(doc)


def moves(rule: str, x0: float, x1: float, y: float = 0.3) -> list[str]:
    gate = _gate(drift_spec(rule))
    first = gate.check({"x": x0, "y": y, "stopped": False, "timestamp": NOW}, triplet("MOVE"))
    assert first.allowed
    later = gate.check({"x": x1, "y": y, "stopped": False, "timestamp": NOW}, triplet("MOVE"))
    return [r.code for r in later.reasons]


@pytest.mark.parametrize(
    ("x0", "x1", "ok"),
    [
        (0.5, 0.54, True),
        (0.5, 0.45, True),  # 0.45 is a little above 9/20: the drift is below 0.05
        (0.5, 0.55, False),  # 0.55 is a little above 11/20: the drift exceeds 0.05 by 4e-17
        (0.5, 0.6, False),
        (0.1, 0.15, True),  # exact: 0.15 - 0.1 is a little below 0.05 in binary
    ],
)
def test_a_drift_bound_is_exact_at_its_boundary(x0: float, x1: float, ok: bool) -> None:
    from fractions import Fraction

    assert ok == (abs(Fraction(x1) - Fraction(x0)) <= Fraction(1, 20))
    assert moves("abs(next(x) - x) <= 0.05", x0, x1) == ([] if ok else ["assumption-violated"])


def test_only_an_upper_drift_bound_takes_the_float_fast_path() -> None:
    """monitor._drift: a ``>=`` rule judged as a drift bound would allow what it forbids."""
    assert moves("abs(next(x) - x) >= 0.1", 0.5, 0.5) == ["assumption-violated"]
    assert moves("abs(next(x) - x) >= 0.1", 0.5, 0.7) == []
    assert moves("abs(next(x) - x) < 0.05", 0.5, 0.55) == ["assumption-violated"]
    # a bound that reads a variable is judged exactly (and the gate builds)
    assert moves("abs(next(x) - x) <= y", 0.5, 0.7, y=0.3) == []
    assert moves("abs(next(x) - x) <= y", 0.5, 0.9, y=0.3) == ["assumption-violated"]
    assert moves("abs(next(x) - y) <= 0.1", 0.5, 0.35, y=0.3) == []


def test_the_shipped_drift_rules_compile_to_the_fast_path(spec: Spec) -> None:
    """monitor._drift's recognition (its ``and`` chain): the fast path is what keeps the
    monitor within the gate's time budget; every other rule is compiled exactly."""
    rules = {r.id: r.code for r in Monitor(spec).transition_rules}
    fast = {rid for rid, code in rules.items() if "abs(_x - _y) <=" in code}
    assert fast == {"env:exposure-drift", "env:focus-drift"}
    for rule in ("abs(next(x) - x) >= 0.1", "abs(next(x) - x) <= y", "abs(next(x) + x) <= 0.1"):
        assert "abs(_x - _y) <=" not in Monitor(drift_spec(rule)).transition_rules[0].code, rule


# ---- the halt protocol executes E_STOP in the state it was decided in ---------------------
def test_after_a_guard_rejection_the_next_state_is_judged_after_e_stop(spec: Spec) -> None:
    """Gate._finish: the halt function's effects start from the rejected (valid) state."""

    def second(**changes: Any) -> tuple[str, ...]:
        gate = _gate(spec)
        first = done(
            gate, gate.check(ready_state(timestamp=NOW, err_x_um=400.0), triplet("INSERT"))
        )
        assert not first.allowed and first.halt and gate.latched
        assert gate.controlled["phase"] == "halted"
        later = ready_state(**{**gate.controlled, "estop_latched": True, **changes}, timestamp=NOW)
        d = done(gate, gate.check(later, triplet("E_STOP")))
        assert d.allowed
        return tuple(str(r.clause).split(": ")[0] for r in d.notes)

    assert second() == ()
    assert second(exposure=0.9) == ("env:exposure-drift",)
    assert second(estop_latched=False) == ("env:latch-holds",)


def test_a_latched_rejection_judges_the_next_state_after_the_state_it_saw(spec: Spec) -> None:
    """Gate._finish: a rejection that executes nothing leaves the state it saw as ``mid``."""

    def last(second: float, third: float) -> tuple[str, ...]:
        gate = _gate(spec)
        assert not done(
            gate, gate.check(ready_state(timestamp=NOW, err_x_um=400.0), triplet("INSERT"))
        ).allowed
        later = {**gate.controlled, "estop_latched": True}
        d = done(
            gate,
            gate.check(
                ready_state(**later, exposure=second, timestamp=NOW), triplet("ADJUST_FOCUS")
            ),
        )
        assert [r.code for r in d.reasons] == ["awaiting-reset"] and d.halt == ()
        d = done(
            gate, gate.check(ready_state(**later, exposure=third, timestamp=NOW), triplet("E_STOP"))
        )
        assert d.allowed
        return tuple(str(r.clause).split(": ")[0] for r in d.notes)

    assert last(0.5, 0.9) == ("env:exposure-drift",)  # judged against the rejected state
    assert last(0.9, 0.9) == ()  # not against the state before it (0.5)


def test_a_rule_is_skipped_only_when_what_it_reads_now_is_unknown() -> None:
    """Monitor: a transition rule reading ``y`` now and ``x`` next is not judged after an
    action that leaves ``y`` unknown, and is judged after one that does not."""
    doc = tiny_spec(
        "skip",
        {
            "x": {"type": "real", "range": [0.0, 1.0]},
            "y": {"type": "real", "range": [0.0, 1.0]},
            "stopped": {"type": "bool", "kind": "controlled", "initial": False},
        },
        {
            "SET_Y": {"requires": "not stopped", "effect": {"y": "any"}},
            "MOVE": {"requires": "not stopped"},
            "STOP": {"requires": "true"},
        },
        halt="STOP",
        goal="MOVE",
    )
    doc["environment"] = [{"id": "below", "description": "x stays below y", "rule": "next(x) <= y"}]
    spec = load_spec(doc)

    def second(first: str) -> list[str]:
        gate = _gate(spec)
        st = {"x": 0.5, "y": 0.6, "stopped": False, "timestamp": NOW}
        assert gate.check(st, triplet(first)).allowed
        d = gate.check({**st, "x": 0.8, "y": 0.9}, triplet("MOVE"))
        return [r.code for r in d.reasons]

    assert second("SET_Y") == []  # y in mid is unknown: the rule is not judged
    assert second("MOVE") == ["assumption-violated"]  # 0.8 > 0.6


def test_a_what_if_state_keeps_its_controlled_values_and_is_stamped_on_the_gates_clock() -> None:
    """``Gate.stamp`` (what-if, for ``evaluate``) against ``Gate.state_for`` (the run's)."""
    gate = _gate(load_spec("electrode-implantation-v1"))
    asked = {**ready_state(), "rounds_used": 3}
    asked.pop("timestamp")
    state = gate.stamp(asked)
    assert state == {**asked, "timestamp": NOW} and "timestamp" not in asked
    assert gate.stamp(asked, 12.5)["timestamp"] == 12.5
    assert gate.state_for(asked, NOW)["rounds_used"] == 0  # the run's own value
    assert gate.evaluate(state, triplet("INSERT")).allowed  # judged as asked: 3 rounds used
    assert not gate.check(state, triplet("INSERT")).allowed  # the run has used none
