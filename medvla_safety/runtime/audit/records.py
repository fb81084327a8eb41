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

from medvla_safety.runtime.audit.chain import EncodedRecord, json_safe, value_json
from medvla_safety.runtime.expr.compile import define_function
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = [
    "MAX_ITEMS",
    "MAX_TEXT",
    "RECORD_KINDS",
    "RECORD_VERSION",
    "RecordKind",
    "completion_record",
    "continuation_record",
    "decision_entry",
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
_BIG: Final = 10**60  # a larger int is stored as its repr
_INF: Final = math.inf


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
        if t is int and abs(value) > _BIG:  # type: ignore[arg-type]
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
            tv = type(v)  # the values render keeps as they are, without a call each
            if (
                tv is bool
                or (tv is float and -_INF < v < _INF)
                or (tv is str and len(v) <= limit)
                or v is None
                or (tv is int and -_BIG <= v <= _BIG)
            ):
                out[key] = v
            else:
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


_DECISION_KEYS: Final = frozenset(
    {"v", "kind", "seq", "time", "spec", "certificate", "state", "proposal", "decision"}
)
_OPTIONAL: Final = frozenset({"opened", "shown", "latency_s"})
_SPEC_TEXT: dict[SpecRef, str] = {}  # a spec's JSON text, by the (frozen) SpecRef itself


def _spec_text(spec: SpecRef) -> str | None:
    """The canonical JSON of ``spec.to_json()``, when it is plain text (None: encode it)."""
    text = _SPEC_TEXT.get(spec)
    if text is None:
        data = spec.to_json()
        if not all(type(v) is str for v in data.values()):
            return None
        if len(_SPEC_TEXT) >= 64:
            _SPEC_TEXT.clear()
        text = _SPEC_TEXT[spec] = value_json(data)
    return text


_STR: Final = frozenset({str})
_PLAIN_JSON: dict[tuple[str, ...], Any] = {}  # the generated encoders, by key sequence


def _plain_value(x: object) -> str:
    """The JSON text of a value :func:`render` keeps as it is; TypeError for any other."""
    t = type(x)
    if x is True or x is False or x is None:
        return value_json(x)
    if (
        (t is float and -_INF < x < _INF)  # type: ignore[operator]
        or (t is int and -_BIG <= x <= _BIG)  # type: ignore[operator]
        or (t is str and len(x) <= MAX_TEXT)  # type: ignore[arg-type]
    ):
        return value_json(x)
    raise TypeError("not a plain value")


def _plain_encoder(sample: dict[str, Any]) -> Any:
    """``enc(d)``: the canonical JSON of a dict ``d`` iterating exactly ``sample``'s keys.

    None when a value is not one :func:`render` keeps as it is. Each value is tested first
    for the type it has in ``sample``; any other takes :func:`_plain_value`, which raises
    for a value render would change.
    """
    if any(len(k) > 200 for k in sample):
        return lambda d: None
    items = []
    namespace: dict[str, Any] = {
        "_inf": math.inf,
        "_big": _BIG,
        "_limit": MAX_TEXT,
        "_fr": float.__repr__,
        "_ir": int.__repr__,
        "_esc": value_json,
        "_plain": _plain_value,
        "_true": "true",
        "_false": "false",
        "_null": "null",
    }
    for i, k in enumerate(sorted(sample)):
        x, t, name = f"_x{i}", type(sample[k]), f"_k{i}"
        namespace[name] = k  # names, not literals: no quoting inside the generated f-string
        namespace[f"_j{i}"] = value_json(k) + ":"
        if t is bool:
            test = f"_true if ({x} := d[{name}]) is True else _false if {x} is False"
        elif t is float:
            test = f"_fr({x}) if type({x} := d[{name}]) is float and -_inf < {x} < _inf"
        elif t is int:
            test = f"_ir({x}) if type({x} := d[{name}]) is int and -_big <= {x} <= _big"
        elif t is str:
            test = f"_esc({x}) if type({x} := d[{name}]) is str and len({x}) <= _limit"
        else:
            test = f"_null if ({x} := d[{name}]) is None"
        items.append(f"{{_j{i}}}{{{test} else _plain({x})}}")
    source = "def enc(d):\n    try:\n        return f'{{" + ",".join(items) + "}}'\n"
    source += "    except TypeError:  # a value render does not keep as it is\n"
    source += "        return None\n"
    return define_function("enc", source, namespace, label="plain-json")


def _plain_json(value: object) -> str | None:
    """The canonical JSON of ``value`` when :func:`render` returns a plain copy of it.

    That is a dict with exact ``str`` keys, at most :data:`MAX_ITEMS`, plain values; for
    anything else None.
    """
    if type(value) is not dict or len(value) > MAX_ITEMS:
        return None
    keys = tuple(value)
    if not _STR.issuperset(map(type, keys)):
        return None
    enc = _PLAIN_JSON.get(keys)
    if enc is None:
        if len(_PLAIN_JSON) >= 64:
            _PLAIN_JSON.clear()
        enc = _PLAIN_JSON[keys] = _plain_encoder(value)
    text: str | None = enc(value)
    return text


def _passed_json(decision: dict[str, Any]) -> str | None:
    """The canonical JSON of a decision that passed without notes (else None)."""
    if len(decision) != 4 or decision.get("reasons") != [] or decision.get("halt") != []:
        return None
    allowed, function = decision.get("allowed"), decision.get("function")
    if type(decision["reasons"]) is not list or type(decision["halt"]) is not list:
        return None
    if type(allowed) is not bool or (function is not None and type(function) is not str):
        return None
    return (
        f'{{"allowed":{"true" if allowed else "false"},"function":{value_json(function)},'
        '"halt":[],"reasons":[]}'
    )


def decision_entry(**fields: Any) -> dict[str, Any]:
    """:func:`decision_record`'s record (same arguments), encoded once for the seal.

    The record holds the same fields, made JSON-safe (as the seal makes them anyway: the
    state and the proposal are rendered already), as an
    :class:`~medvla_safety.runtime.audit.chain.EncodedRecord` carrying its canonical
    encoding: a :class:`~medvla_safety.runtime.audit.sinks.JsonlAuditLog` writes exactly the
    line it writes for :func:`decision_record`'s dict, without encoding the record again. A
    record with a field that is not plain (a non-finite time, a non-text certificate, ...)
    is returned as :func:`decision_record` makes it.
    """
    state = fields.get("state")
    state_text = _plain_json(state)
    if state_text is None:
        rec = decision_record(**fields)
    else:  # a plain state: render would return a copy of it
        assert isinstance(state, dict)
        rec = decision_record(**{**fields, "state": None})
        rec["state"] = state.copy()
    seq, time, cert = rec["seq"], rec["time"], rec["certificate"]
    opened = rec.get("opened")
    spec_text = _spec_text(fields["spec"])
    if (
        type(seq) is not int
        or type(time) is not float
        or not math.isfinite(time)
        or (cert is not None and type(cert) is not str)
        or (opened is not None and type(opened) is not int)
        or spec_text is None
        or rec.keys() - _OPTIONAL != _DECISION_KEYS
    ):
        return rec
    decision = rec["decision"]
    decision_text = _passed_json(decision)
    if decision_text is None:
        decision = rec["decision"] = json_safe(decision)
        decision_text = value_json(decision)
    low = f'"certificate":{value_json(cert)},"decision":{decision_text}'
    mid = '"kind":"decision"'
    shown = ""
    if "latency_s" in rec:  # each on its own: a record may hold one without the other
        mid += f',"latency_s":{value_json(rec["latency_s"])}'
    if "shown" in rec:
        shown = f',"shown":{value_json(rec["shown"])}'
    high1 = "" if opened is None else f'"opened":{int.__repr__(opened)}'
    high2 = (
        f'"proposal":{value_json(rec["proposal"])},"seq":{int.__repr__(seq)}{shown},'
        f'"spec":{spec_text},"state":{state_text or value_json(rec["state"])},'
        f'"time":{float.__repr__(time)},"v":{RECORD_VERSION}'
    )
    return EncodedRecord(rec, (low, mid, high1, high2))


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
