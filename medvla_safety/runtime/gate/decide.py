"""One decision's checks, in order: the state, the action space, the run, the latch, the guard.

:func:`decide` is what :meth:`Gate.check <medvla_safety.runtime.gate.gate.Gate.check>` and
:meth:`~medvla_safety.runtime.gate.gate.Gate.evaluate` run: the common case (a remembered
proposal on a plain state, in a plain run) in one generated step
(:class:`~medvla_safety.runtime.gate.fast.FastSteps`, :func:`fast_verdict`), anything else the
full way, which names every problem. Both give the same verdict (tested).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from medvla_safety.runtime.gate.decision import Check, Reason, Verdict
from medvla_safety.runtime.gate.fast import START, WHAT_IF
from medvla_safety.runtime.gate.monitor import run_problem
from medvla_safety.runtime.gate.proposal import ParseFailure, Proposal
from medvla_safety.runtime.gate.state import TIMESTAMP

if TYPE_CHECKING:
    from medvla_safety.runtime.gate.gate import Gate

__all__ = ["decide", "fast_verdict"]

_tuple = tuple.__new__


def decide(
    gate: Gate,
    state: Mapping[str, Any],
    proposal: str | Proposal,
    now: float,
    clock_problem: Reason | None,
    latched: bool,
    live: bool = True,
    all_reasons: bool = True,
    values: bool = True,
) -> Verdict:
    """The checks of one decision (``Gate.check`` with ``live``; ``Gate.evaluate`` without)."""
    rt = gate._rt
    # a remembered text's parse (its function known), read once for both paths
    hit = gate._parsed.memo.get(proposal) if type(proposal) is str else None
    if clock_problem is None and not latched and type(hit) is Proposal:
        fast = fast_verdict(gate, hit.function, state, now, live, all_reasons, values)
        if fast is not None:
            return fast
    # the state, read once: everything below reads only the copy
    problem: Reason | None = None
    snap = rt.fast_snapshot(state, now) if clock_problem is None else None
    if snap is not None:  # a plain, valid, fresh state (the full validation would agree)
        if live:
            problem = gate._ready.before(snap[TIMESTAMP])
    else:
        snap, shape = rt.validator.snapshot(state)
        if shape is not None:
            problem = Reason(Check.STATE, shape.code, shape.message)
        elif clock_problem is not None:
            problem = clock_problem
        else:
            assert snap is not None
            found = rt.validator.check(snap, now)
            if found is not None:
                problem = Reason(Check.STATE, found.code, found.message)
            elif live:
                problem = gate._ready.before(snap[TIMESTAMP])
    recorded: object = snap if snap is not None else state
    valid = snap if problem is None else None
    # check 1: the action space
    if isinstance(proposal, Proposal):
        parsed = gate._parsed(proposal.raw)
        if isinstance(parsed, Proposal) and parsed.function != proposal.function:
            reason = Reason(
                Check.ACTION_SPACE,
                "inconsistent-proposal",
                f"the proposal says {proposal.function!r} but its raw text "
                f"names {parsed.function!r}",
            )
            return Verdict(None, (reason,), recorded, valid)
    else:  # the remembered parse, else the memo's call
        parsed = hit or gate._parsed(proposal)
    if isinstance(parsed, ParseFailure):
        reason = Reason(Check.ACTION_SPACE, parsed.code, parsed.message)
        return Verdict(None, (reason,), recorded, valid)
    function = parsed.function
    halt = gate._halt
    if live and problem is None and not (latched and function != halt):
        # the run: the gate's own controlled variables, and the monitored assumptions
        assert snap is not None
        problem = run_problem(gate._runtime, rt.monitor, snap)
    # check 2a: the state (the halt function, when its guard is `true`, always passes)
    if problem is not None:
        if function == halt and rt.halt_always:
            return Verdict(function, (), recorded, None, (problem,))
        return Verdict(function, (problem,), recorded, None)
    assert snap is not None
    # the latch: after a rejection only the halt function passes, until an operator reset
    if latched and function != halt:
        reason = Reason(
            Check.LATCHED,
            "awaiting-reset",
            f"the gate is halted after a rejection; only {halt} is allowed until an operator reset",
        )
        return Verdict(function, (reason,), snap, snap)
    # check 2b: the compiled guard
    if rt.guards[function](snap):  # Verdict(function, (), snap, snap), one C call
        return _tuple(Verdict, (function, (), snap, snap, (), True))
    why = rt.explainer.reasons(function, snap, all_reasons, values)
    return _tuple(Verdict, (function, why, snap, snap, (), True))


def fast_verdict(
    gate: Gate,
    function: str,
    state: Mapping[str, Any],
    now: float,
    live: bool,
    all_reasons: bool,
    values: bool,
) -> Verdict | None:
    """The common decision in one generated step (:class:`FastSteps`), else None."""
    run = gate._runtime
    if not live:
        key: object = WHAT_IF
    elif run.lost or run.pending or not gate._rt.plain_runs:
        return None
    else:
        key = START if run.mid is None else run.skip
    steps = gate._rt.steps
    step = steps.by_key.get(key, {}).get(function) or steps.build(function, key, run.names)
    got = step(state, now, run.values, run.mid)
    if got is None:
        return None
    snap = got if type(got) is dict else got[0]
    if live and gate._ready.before(snap[TIMESTAMP]) is not None:
        return None
    if got is snap:  # Verdict(function, (), snap, snap, (), True), one C call
        return _tuple(Verdict, (function, (), snap, snap, (), True))
    why = gate._rt.explainer.reasons(function, snap, all_reasons, values)
    return _tuple(Verdict, (function, why, snap, snap, (), True))
