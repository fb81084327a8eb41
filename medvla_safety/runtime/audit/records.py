"""The audit record schema: what the gate writes, and its version.

Every record carries ``v`` (:data:`RECORD_VERSION`), ``kind``, ``seq``, ``time`` and the
spec it was made under (:class:`~medvla_safety.runtime.spec.ref.SpecRef`'s JSON form); the sink adds
``prev`` and ``hash`` when it chains the record.

Example:
    >>> from medvla_safety.runtime.spec.ref import SpecRef
    >>> rec = reset_record(seq=3, time=0.0, spec=SpecRef("x-v1", "1.0.0", "0" * 64),
    ...                    operator="ana", reason="checked", cleared=[])
    >>> rec["v"], rec["kind"], rec["spec"]["id"]
    (3, 'reset', 'x-v1')
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from typing import Any, Final, Literal

from medvla_safety.runtime.spec.ref import SpecRef

__all__ = [
    "MAX_ITEMS",
    "MAX_TEXT",
    "RECORD_KINDS",
    "RECORD_VERSION",
    "RecordKind",
    "completion_record",
    "continuation_record",
    "decision_record",
    "render",
    "reset_record",
]

RECORD_VERSION: Final = 3
"""The version of the record schema; a change to the fields below bumps it.

1: the first schema. 2: a reset record names the operator ``action`` it applied (a v1 reset
does not say, so ``conform`` can check it only by the controlled values it left), and the
``continuation`` kind exists (a shield's continuing command, judged inside the execution
window of the function a decision allowed), and the gate's records carry ``opened``: the
sequence number of the first record the writing gate made, so a new gate on a log (a new run,
at the initial values, unlatched) shows in it. 3: a decision judged on a state measured
after the proposer answered (decide, then check fresh) may carry ``shown`` (the state the
proposer was shown) and ``latency_s`` (the decision latency, shown → answer), and a
``state/world-moved`` rejection runs no halt protocol; a rejection recorded without judging an
answer (``Gate.reject``: a timeout, a late or failed answer) may carry ``latency_s`` alone.
Every earlier field is kept as it was."""

RecordKind = Literal[
    "decision", "reset", "continuation", "completion", "unrecorded", "checkpoint", "repair"
]
"""``decision`` and ``reset`` come from the gate; ``continuation`` from a shield admitting a
command that continues an allowed function; ``unrecorded`` (records lost to a failed write)
and ``checkpoint`` (signed: on close, and periodic) from the log itself; ``repair`` (a torn
last record cut off, naming its bytes' offset, length and sha256) from
:func:`~medvla_safety.runtime.audit.log.repair_log`."""
RECORD_KINDS: Final[tuple[RecordKind, ...]] = (
    "decision",
    "reset",
    "continuation",
    "completion",
    "unrecorded",
    "checkpoint",
    "repair",
)


MAX_TEXT: Final = 4096
"""A recorded text (a state value, a repr) longer than this is stored truncated, with its hash."""
MAX_ITEMS: Final = 64
"""A recorded container keeps at most this many items (the rest are counted, not stored)."""
_MAX_DEPTH: Final = 6


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()


def _clip(text: str, limit: int) -> str | dict[str, Any]:
    if len(text) <= limit:
        return text
    return {"$truncated": text[:limit], "$length": len(text), "$sha256": _digest(text)}


def _safe_repr(value: object, limit: int) -> dict[str, Any]:
    try:
        name = type(value).__name__
    except Exception:  # pragma: no cover - type() of anything has a name
        name = "?"
    try:
        text = repr(value)
        if type(text) is not str:
            raise TypeError("__repr__ returned a non-string")
    except BaseException as exc:  # never let a lying object stop the record
        if not isinstance(exc, Exception):
            raise
        return {"$unprintable": type(exc).__name__, "$type": name}
    return {"$repr": _clip(text, limit), "$type": name}


def render(value: object, limit: int = MAX_TEXT, depth: int = 0) -> Any:
    """A JSON-ready, bounded rendering of ``value`` that never raises for what it is given.

    Exact ``bool``/``int``/``float``/``str``/``None`` are kept (non-finite floats tagged, texts
    over ``limit`` characters stored truncated with the full text's sha256 and length); plain
    ``dict``/``list``/``tuple`` are rendered item by item, at most :data:`MAX_ITEMS` of them;
    anything else (subclasses included, whose methods could lie or raise) is stored as its
    ``repr`` and type, or as ``$unprintable`` when its ``repr`` raises.

    Example:
        >>> render({"x": float("nan"), "y": "a" * 5}, limit=3)["y"]["$length"]
        5
    """
    t = type(value)
    if value is None or t is bool or t is int:
        if t is int and abs(value) > 10**60:  # type: ignore[arg-type]
            return _safe_repr(value, limit)
        return value
    if t is float:
        return value if math.isfinite(value) else {"$float": repr(value)}  # type: ignore[arg-type]
    if t is str:
        return _clip(value, limit)  # type: ignore[arg-type]
    if depth >= _MAX_DEPTH:
        return {"$type": t.__name__, "$depth": depth}
    if t is dict:
        items = list(value.items())  # type: ignore[attr-defined]
        out: dict[str, Any] = {}
        for k, v in items[:MAX_ITEMS]:
            key = k if type(k) is str and len(k) <= 200 else _key(k)
            out[key] = render(v, limit, depth + 1)
        if len(items) > MAX_ITEMS:
            out["$more"] = len(items) - MAX_ITEMS
        return out
    if t is list or t is tuple:
        seq = list(value)  # type: ignore[call-overload]
        rendered = [render(v, limit, depth + 1) for v in seq[:MAX_ITEMS]]
        if len(seq) > MAX_ITEMS:
            rendered.append({"$more": len(seq) - MAX_ITEMS})
        return rendered
    return _safe_repr(value, limit)


def _key(key: object) -> str:
    shown = _safe_repr(key, 200)
    text = shown.get("$repr", shown.get("$unprintable", "?"))
    return f"$key:{text if isinstance(text, str) else text['$truncated']}"


class _Unset:
    """The type of :data:`UNSET`: a field left out of a record."""


UNSET: Final = _Unset()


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
    max_text: int = MAX_TEXT,
    opened: int | None = None,
    shown: object = UNSET,
    latency_s: float | None = None,
) -> dict[str, Any]:
    """The record of one gate decision, written before the decision is returned.

    The state and the proposal are stored through :func:`render`: bounded (an over-long value
    is stored truncated, with the full value's sha256) and safe (a value whose ``repr``
    raises is recorded as unprintable), so every decision can be recorded.

    Args:
        seq: The decision's sequence number.
        time: When it was made (gate clock).
        spec: The spec enforced.
        certificate: The proof certificate's hash (None for an unverified gate).
        state: The state checked, as given.
        proposal: The proposal's raw text (or what was passed instead).
        decision: The decision's JSON form (``Decision.to_json()``).
        max_text: The proposal's text is kept whole up to this many characters.
        opened: (schema 2) The sequence number of the first record of the gate that writes
            this one (a new gate on a log starts a new run); left out when None.
        shown: (schema 3) The state the proposer was shown, when ``state`` was measured again
            after its answer; left out when not given.
        latency_s: (schema 3) The decision latency (shown → answer, seconds): written with
            ``shown`` (null when unknown), and without it when given (``Gate.reject``).
    """
    out = {
        **_header("decision", seq, time, spec),
        "certificate": certificate,
        "state": render(state),
        "proposal": render(proposal, max(max_text, MAX_TEXT)),
        "decision": dict(decision),
    }
    if opened is not None:
        out["opened"] = opened
    if not isinstance(shown, _Unset):
        out["shown"] = render(shown)
    if not isinstance(shown, _Unset) or latency_s is not None:
        out["latency_s"] = render(latency_s)
    return out


def reset_record(
    *,
    seq: int,
    time: float,
    spec: SpecRef,
    operator: str,
    reason: str,
    cleared: Sequence[Mapping[str, Any]],
    restart: bool = False,
    controlled: Mapping[str, Any] | None = None,
    action: str | _Unset | None = UNSET,
    opened: int | None = None,
) -> dict[str, Any]:
    """The record of an operator reset: who cleared the latch, why, and which reasons.

    ``restart`` marks a new run (the controlled variables back at their initial values);
    ``controlled`` holds the gate's controlled variables after the reset, when given;
    ``action`` (schema 2) the label of the operator action the reset applied
    (``operator:reset``), or None when it applied none; left out, the record does not say;
    ``opened`` as for :func:`decision_record`.
    """
    out = {
        **_header("reset", seq, time, spec),
        "operator": operator,
        "reason": reason,
        "cleared": [dict(r) for r in cleared],
    }
    if restart:
        out["restart"] = True
    if controlled is not None:
        out["controlled"] = render(dict(controlled))
    if not isinstance(action, _Unset):
        out["action"] = action
    if opened is not None:
        out["opened"] = opened
    return out


def continuation_record(
    *,
    seq: int,
    time: float,
    spec: SpecRef,
    function: str,
    started: int,
    state: object,
    ends: float | None = None,
) -> dict[str, Any]:
    """The record of a command a shield admitted as continuing an allowed function.

    Args:
        seq: The record's sequence number (the gate's sequence).
        time: When the command was admitted (gate clock).
        spec: The spec enforced.
        function: The function it continues (e.g. ``INSERT``).
        started: The sequence number of the decision that allowed that function.
        state: The state measured just before the command, which the shield judged.
        ends: When the command ends (gate clock), when known; it must lie within the
            function's ``time.duration_s`` of the decision that allowed it.
    """
    out = {
        **_header("continuation", seq, time, spec),
        "function": function,
        "started": started,
        "state": render(state),
    }
    if ends is not None:
        out["ends"] = ends
    return out


def completion_record(
    *, time: float, spec: SpecRef, function: str, at: float, opened: int | None = None
) -> dict[str, Any]:
    """The record of a plant's report that the last executed function finished at ``at``.

    It has no sequence number (it is not a decision; like a checkpoint it keeps the count
    going), and it moves the bound the next judged state must be measured after: ``at``
    instead of the decision time + the function's ``time.duration_s``.

    Args:
        time: When the gate took the report (gate clock).
        spec: The spec enforced.
        function: The function reported finished (the last one the gate executed).
        at: When it finished, on the clock of the states' timestamps.
        opened: The writing gate's first sequence number.
    """
    out: dict[str, Any] = {
        "v": RECORD_VERSION,
        "kind": "completion",
        "time": time,
        "spec": spec.to_json(),
        "function": function,
        "at": at,
    }
    if opened is not None:
        out["opened"] = opened
    return out
