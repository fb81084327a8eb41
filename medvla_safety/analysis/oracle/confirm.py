"""Confirming a counterexample: is a given trace a real path that breaks the property?"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import StrEnum

from medvla_safety.analysis.oracle.check import Outcome, _Checker
from medvla_safety.analysis.oracle.extended import EXTENDED_CHECKS, broken_by_step, is_extended_step
from medvla_safety.analysis.oracle.space import Limits, Space, State, TooLarge
from medvla_safety.runtime.spec.compiled import Property, Spec

__all__ = ["Confirmation", "confirm_trace"]

_WIDE = Limits(max_int_values=100_000, max_env=10**12, max_space=10**12)


class Confirmation(StrEnum):
    """What the oracle makes of a counterexample."""

    CONFIRMED = "confirmed"
    """A real path of the model (from an initial state when it says so) that breaks it."""
    INVALID = "invalid"
    """Not a path of the model, or the property holds along it (exactly)."""
    UNDECIDED = "undecided"
    """The oracle cannot tell (a grid may miss the step; a kind it does not replay)."""


def _prop(spec: Spec, prop_id: str) -> Property | None:
    for p in spec.properties:
        if p.id == prop_id:
            return p
    return None


def confirm_trace(
    spec: Spec,
    prop_id: str,
    steps: Sequence[tuple[Mapping[str, object], str | None]],
    *,
    from_init: bool = True,
) -> tuple[Confirmation, str]:
    """Check a counterexample of ``prop_id`` against the model, exactly.

    Args:
        spec: The spec.
        prop_id: The property (or ``wf:…`` check) the trace refutes.
        steps: The trace: each state (every variable, hidden ones included) and the action
            taken from it (None at the end).
        from_init: The trace claims to start in an initial state.

    Returns:
        The confirmation and one line saying why.
    """
    try:
        sp = Space.build(spec, _WIDE)
    except TooLarge as e:
        return Confirmation.UNDECIDED, str(e)
    try:
        states = [sp.as_state(s) for s, _ in steps]
    except (KeyError, TypeError) as e:
        return Confirmation.INVALID, f"a trace state is not a state of the spec: {e}"
    if not states:
        return Confirmation.INVALID, "an empty trace"
    off_grid = Confirmation.UNDECIDED if sp.gridded else Confirmation.INVALID
    for i, s in enumerate(states):
        if not sp.facts(s):
            return Confirmation.INVALID, f"state {i} breaks a domain or an assumption"
    if from_init and not sp.is_initial(states[0]):
        return Confirmation.INVALID, "the first state is not an initial state"
    if prop_id in EXTENDED_CHECKS:
        return _confirm_extended(sp, prop_id, states, [label for _, label in steps])
    sp.reachable[states[0]] = None
    sp.initial = [states[0]] if from_init else []
    for i in range(len(states) - 1):
        label = steps[i][1]
        action = sp.action(label) if label is not None else None
        if action is None or label is None:
            return Confirmation.INVALID, f"step {i}: no action {label!r}"
        if not sp.is_step(action, states[i], states[i + 1]):
            return off_grid, f"step {i}: {label} cannot lead to state {i + 1}"
        sp.edges.setdefault(states[i], []).append((label, states[i + 1]))
        sp.reachable.setdefault(states[i + 1], (states[i], label))
    for s in states:
        sp.edges.setdefault(s, [])
    ck = _Checker(sp)
    if prop_id == "wf:effects-in-domain":
        r = ck.wf_effects()
    elif prop_id == "wf:steps-complete":
        r = ck.wf_steps()
    else:
        prop = _prop(spec, prop_id)
        if prop is None:
            return Confirmation.UNDECIDED, f"no property {prop_id!r} the oracle replays"
        if prop.kind == "recovery":
            if ck.can_recover(states[0], prop):
                return Confirmation.INVALID, "the function can restore from the first state"
            assert prop.condition is not None
            if not sp.holds(prop.condition, states[0]):
                return Confirmation.INVALID, "the first state does not satisfy 'when'"
            if sp.gridded:
                return Confirmation.UNDECIDED, "no recovering run on the grid (reals)"
            return Confirmation.CONFIRMED, "no run of the function restores from it"
        handler = {
            "invariant": ck.invariant,
            "always_enabled": ck.always_enabled,
            "action": ck.action,
            "latch": ck.latch,
            "terminates": ck.terminates,
            "step": ck.step,
        }.get(prop.kind)
        if handler is None:
            return Confirmation.UNDECIDED, f"the oracle does not replay {prop.kind} traces"
        r = handler(prop)
    if r.outcome is Outcome.VIOLATED:
        return Confirmation.CONFIRMED, r.reason
    if r.outcome is Outcome.UNSUPPORTED:
        return Confirmation.UNDECIDED, r.reason
    if not r.authoritative:
        return Confirmation.UNDECIDED, "the property holds at the grid points replayed"
    return Confirmation.INVALID, "the property holds along the trace"


def _confirm_extended(
    sp: Space, check_id: str, states: list[State], labels: list[str | None]
) -> tuple[Confirmation, str]:
    """A re-ask's or a reset's counterexample: two decision states, one such step between.

    The prover's first state satisfies the properties it proved but need not be reachable, so
    the path is not replayed from an initial state: the step must be a re-ask (the controlled
    values kept, the environment's transition rules) or a reset (the reset action's effects on
    the controlled values), and a safety property true before it must fail after it (for a
    re-ask, also across it: a latch's flag, a ``step`` relation).
    """
    how = "re-ask" if check_id == EXTENDED_CHECKS[0] else "reset"
    if len(states) != 2 or labels[0] is None:
        return Confirmation.INVALID, f"expected two states and the {how} between them"
    if not is_extended_step(sp, check_id, states[0], states[1]):
        off_grid = Confirmation.UNDECIDED if sp.gridded else Confirmation.INVALID
        return off_grid, f"state 1 does not follow state 0 by a {how}"
    broken = broken_by_step(sp, check_id, states[0], labels[0], states[1])
    if broken:
        return Confirmation.CONFIRMED, f"the {how} breaks {', '.join(map(repr, broken))}"
    return Confirmation.INVALID, f"no safety property true before the {how} fails after it"
