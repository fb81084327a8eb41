"""The audit record schema: what the gate writes, and its version.

Every record carries ``v`` (:data:`RECORD_VERSION`), ``kind``, ``seq``, ``time`` and the
spec it was made under (:class:`~medvla_safety.spec.ref.SpecRef`'s JSON form); the sink adds
``prev`` and ``hash`` when it chains the record.

Example:
    >>> from medvla_safety.spec.ref import SpecRef
    >>> rec = reset_record(seq=3, time=0.0, spec=SpecRef("x-v1", "1.0.0", "0" * 64),
    ...                    operator="ana", reason="checked", cleared=[])
    >>> rec["v"], rec["kind"], rec["spec"]["id"]
    (1, 'reset', 'x-v1')
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Final, Literal

from medvla_safety.spec.ref import SpecRef

__all__ = ["RECORD_KINDS", "RECORD_VERSION", "RecordKind", "decision_record", "reset_record"]

RECORD_VERSION: Final = 1
"""The version of the record schema; a change to the fields below bumps it."""

RecordKind = Literal["decision", "reset"]
RECORD_KINDS: Final[tuple[RecordKind, ...]] = ("decision", "reset")


def _header(kind: RecordKind, seq: int, time: float, spec: SpecRef) -> dict[str, Any]:
    return {"v": RECORD_VERSION, "kind": kind, "seq": seq, "time": time, "spec": spec.to_json()}


def decision_record(
    *,
    seq: int,
    time: float,
    spec: SpecRef,
    certificate: str | None,
    state: object,
    proposal: object,
    decision: Mapping[str, Any],
) -> dict[str, Any]:
    """The record of one gate decision, written before the decision is returned.

    Args:
        seq: The decision's sequence number.
        time: When it was made (gate clock).
        spec: The spec enforced.
        certificate: The proof certificate's hash (None for an unverified gate).
        state: The state checked, as given.
        proposal: The proposal's raw text (or what was passed instead).
        decision: The decision's JSON form (``Decision.to_json()``).
    """
    return {
        **_header("decision", seq, time, spec),
        "certificate": certificate,
        "state": dict(state) if isinstance(state, Mapping) else state,
        "proposal": proposal,
        "decision": dict(decision),
    }


def reset_record(
    *,
    seq: int,
    time: float,
    spec: SpecRef,
    operator: str,
    reason: str,
    cleared: Sequence[Mapping[str, Any]],
) -> dict[str, Any]:
    """The record of an operator reset: who cleared the latch, why, and which reasons."""
    return {
        **_header("reset", seq, time, spec),
        "operator": operator,
        "reason": reason,
        "cleared": [dict(r) for r in cleared],
    }
