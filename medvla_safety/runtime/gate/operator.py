"""Reports to the gate from outside a decision, each recorded before it counts.

The operator's reset after a handover or restart (:meth:`Gate.reset
<medvla_safety.runtime.gate.gate.Gate.reset>` and :meth:`Gate.restart
<medvla_safety.runtime.gate.gate.Gate.restart>` run :func:`operate`), and the plant's report that
the
last executed function finished (:meth:`Gate.completed
<medvla_safety.runtime.gate.gate.Gate.completed>` runs :func:`report_completion`).
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

from medvla_safety.errors import AuditError, GateConfigError
from medvla_safety.runtime.audit.records import completion_record, reset_record
from medvla_safety.runtime.gate.decision import safe_text

if TYPE_CHECKING:
    from medvla_safety.runtime.gate.gate import Gate

__all__ = ["operate", "report_completion"]

log = logging.getLogger("medvla_safety.gate")


def operate(gate: Gate, operator: str, reason: str, *, restart: bool) -> int:
    """Reset (``restart=False``) or restart ``gate`` for ``operator``; the record's sequence.

    The gate's controlled variables are restored when the record cannot be written.

    Raises:
        GateConfigError: For an empty operator or reason.
        AuditError: When the record cannot be written (the gate is then unchanged).
    """
    for label, value in (("operator", operator), ("reason", reason)):
        if type(value) is not str or not value.strip() or len(value) > 500:
            raise GateConfigError(f"reset needs a non-empty {label} (at most 500 characters)")
    with gate._lock:
        runtime = gate._runtime
        saved = (dict(runtime.values), dict(runtime.pending), runtime.mid, runtime.skip)
        saved_lost, saved_held = runtime.lost, dict(runtime.held)
        if restart:
            runtime.restart()
        else:
            runtime.reset(gate._reset_label)
        gate._seq += 1
        now, _ = gate._read_clock(advance=True)
        record = reset_record(
            seq=gate._seq,
            time=now,
            spec=gate.spec.ref,
            operator=operator,
            reason=reason,
            cleared=[r.to_json() for r in gate._latched or ()],
            restart=restart,
            controlled=runtime.values,
            action=None if restart else gate._reset_label,
            opened=gate._opened,
        )
        if gate.audit is not None:
            try:
                gate.audit.append(record)
            except Exception as exc:
                runtime.values, runtime.pending, runtime.mid, runtime.skip = saved
                runtime.lost, runtime.held = saved_lost, saved_held
                raise AuditError(f"reset not recorded, latch kept: {exc}") from None
        gate._latched = None
        gate._fresh = restart
        if restart:
            gate._ready.last = None  # a new run: nothing of the old one is in progress
        # a reset keeps the rule for the last executed function: its effects on the gate's
        # controlled variables need no measurement, and wf:reset-keeps-invariants proves
        # every state property for whatever the operator left the observed ones at
        log.warning("gate %s by %s: %s", "restart" if restart else "reset", operator, reason)
        return gate._seq


def report_completion(gate: Gate, function: str, at: float) -> None:
    """The plant reports that ``gate``'s last executed ``function`` finished at ``at``.

    Raises:
        GateConfigError: See :meth:`Gate.completed
        <medvla_safety.runtime.gate.gate.Gate.completed>`.
        AuditError: The completion record could not be written (the report is dropped).
    """
    if type(at) is int:
        at = float(at)
    if type(at) is not float or not math.isfinite(at):
        raise GateConfigError(f"completed: at must be a finite number, not {safe_text(at)}")
    with gate._lock:
        last = gate._ready.check_completion(function, at)
        if gate.audit is not None:
            # recorded before it counts: conform then checks the run against the report
            record = completion_record(
                time=gate.clock(),
                spec=gate.spec.ref,
                function=function,
                at=at,
                opened=gate._opened,
            )
            try:
                gate.audit.append(record)
            except Exception as exc:
                raise AuditError(
                    f"completion of {function} not recorded ({safe_text(exc)}); the gate keeps "
                    "its own rule (decision + duration + clock skew)"
                ) from None
        gate._ready.completed(last, at)
