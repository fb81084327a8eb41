"""What the gate records of a decision: the audit write, and a world that moved meanwhile.

:func:`record_decision` writes a decision before it is returned (a failed write is a
rejection); :func:`outside` is the verdict of a rejection decided outside the gate
(``Gate.reject``). :func:`world_moved` is the decide-then-check rule:

When the proposer answered on one state (``shown``) and the gate judges its proposal on the
state measured after the answer, a guard that held in ``shown`` and fails now means the world
moved while the model thought. The rejection then says so first (``state/world-moved``) and
does not halt: nothing executes, so the controller may ask again on the fresh state
(docs/gate.md, "Decide, then check fresh").
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from medvla_safety.runtime.audit.records import decision_entry
from medvla_safety.runtime.gate.decision import (
    WORLD_MOVED,
    Check,
    Decision,
    Reason,
    Verdict,
    safe_text,
)
from medvla_safety.runtime.gate.halt import run_halt
from medvla_safety.runtime.gate.state import TIMESTAMP

if TYPE_CHECKING:
    from medvla_safety.runtime.gate.build import Runtime
    from medvla_safety.runtime.gate.gate import Gate

__all__ = ["outside", "record_decision", "world_moved"]

log = logging.getLogger("medvla_safety.gate")


def outside(
    rt: Runtime, state: Mapping[str, Any], reason: Reason, now: float, clock_problem: Reason | None
) -> Verdict:
    """The verdict of a rejection decided outside the gate (``Gate.reject``), for ``state``.

    The state is recorded as read (as given when it cannot be read); the gate's run follows it
    only when it is a valid state of the spec at ``now``.
    """
    snap: dict[str, Any] | None = None
    valid: dict[str, Any] | None = None
    try:
        snap, problem = rt.validator.snapshot(state)
        if (
            snap is not None
            and problem is None
            and clock_problem is None
            and rt.validator.check(snap, now) is None
        ):
            valid = snap
    except Exception:  # the rejection stands; the state is recorded as unreadable
        snap = None
    return Verdict(None, (reason,), snap if snap is not None else state, valid)


def world_moved(rt: Runtime, verdict: Verdict, shown: Mapping[str, Any]) -> Verdict:
    """``verdict`` as world-moved when only the guard failed and it held in ``shown``.

    ``shown`` must itself be a valid state of the spec (its age aside); any doubt leaves the
    rejection as it is, halt included.
    """
    function = verdict.function
    if function is None or any(r.check is not Check.GUARD for r in verdict.reasons):
        return verdict
    try:  # the state shown must be a valid state of the spec (its age aside)
        snap, problem = rt.validator.snapshot(shown)
        if problem is not None or snap is None:
            return verdict
        if rt.validator.check(snap, float(snap[TIMESTAMP])) is not None:
            return verdict
        if not rt.guards[function](snap):
            return verdict
    except Exception:  # a state shown that cannot be judged: the rejection stands as it is
        return verdict
    moved = Reason(
        Check.STATE,
        WORLD_MOVED,
        f"{function} was allowed in the state shown to the proposer (measured at "
        f"{snap.get(TIMESTAMP)!r}) but not in the state measured after its answer: "
        "nothing executes and nothing halts; ask again on the fresh state",
    )
    return verdict._replace(reasons=(moved, *verdict.reasons), halts=False)


def record_decision(
    gate: Gate,
    decision: Decision,
    state: object,
    raw: object,
    interrupted: list[BaseException],
    shown: tuple[Mapping[str, Any] | None, float | None] | None = None,
) -> Decision:
    """Write ``decision`` to the gate's audit log before it is returned.

    A write that fails turns the decision into a rejection (``audit/write-failed``) and runs
    the halt protocol, unless the gate was already latched by a rejection.
    """
    assert gate.audit is not None
    try:
        # (state shown or None, decision latency): a rejection through Gate.reject has no
        # second state, only its latency
        extra: dict[str, Any] = {}
        if shown is not None:
            extra = {"latency_s": shown[1]}
            if shown[0] is not None:
                extra["shown"] = shown[0]
        record = decision_entry(
            seq=decision.sequence,
            time=decision.time,
            spec=decision.spec,
            certificate=decision.certificate_sha256,
            state=state,
            proposal=raw,
            decision=decision.to_json(),
            max_text=4 * gate._rt.max_chars,
            opened=gate._opened,
            **extra,
        )
        gate.audit.append(record)
        return decision
    except Exception as exc:
        log.critical("audit write failed (%s); rejecting", exc)
        reasons = (*decision.reasons, Reason(Check.AUDIT, "write-failed", safe_text(exc)))
        halt = decision.halt
        if gate._latched is None or decision.allowed:
            gate._latched = reasons
            halt = run_halt(gate.hooks, reasons, interrupted)
        return decision._replace(allowed=False, reasons=reasons, halt=halt)
