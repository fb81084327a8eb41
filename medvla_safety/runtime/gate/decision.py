"""The gate's answers: a :class:`Decision`, its :class:`Reason` list and the halt steps run.

Decisions are values, not exceptions: a rejected proposal is a ``Decision`` with
``allowed=False`` and at least one reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any, NamedTuple

from medvla_safety.runtime.spec.ref import SpecRef

__all__ = ["WORLD_MOVED", "Check", "Decision", "HaltStep", "Reason"]

WORLD_MOVED = "world-moved"
"""The code of a ``state`` rejection of a proposal that the state shown to the proposer allowed
and the state measured after its answer does not: nothing executes and no halt runs (the
decision is asked again on the fresh state; see docs/gate.md, "Decide, then check fresh")."""


class Check(StrEnum):
    """Which check a rejection comes from (the ``check`` of a :class:`Reason`)."""

    ACTION_SPACE = "action-space"
    """Check 1: the raw output does not name one of the spec's functions."""
    STATE = "state"
    """Check 2a: the state is invalid (missing, mistyped, out of domain, stale)."""
    GUARD = "guard"
    """Check 2b: the function's precondition is false."""
    ASSUMPTION = "assumption"
    """The state breaks an environment rule or assumption of the spec the gate monitors."""
    LATCHED = "latched"
    """The gate is halted after a rejection, until an operator reset."""
    PROPOSER = "proposer"
    """The proposer failed or answered an older observation (recorded with ``reject``)."""
    AUDIT = "audit"
    """The decision could not be recorded."""
    INTERNAL = "internal"
    """An exception inside the gate."""


@dataclass(frozen=True, slots=True)
class Reason:
    """Why a proposal was rejected (or, for allowed ones, nothing).

    Attributes:
        check: Which check rejected it (a :class:`Check`; it compares equal to its text,
            ``"action-space"``, ``"state"``, ``"guard"``, ``"latched"``, ``"proposer"``,
            ``"audit"`` or ``"internal"``).
        code: A stable code within the check (``unknown-function``, ``stale``, …).
        message: What was wrong, for people.
        clause: For guard failures, ``FUNCTION.clause`` and the failing condition.
    """

    check: Check
    code: str
    message: str
    clause: str | None = None

    def __post_init__(self) -> None:
        if type(self.check) is not Check:  # a known check, never free text
            object.__setattr__(self, "check", Check(self.check))

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "check": self.check.value,
            "code": self.code,
            "message": self.message,
            "clause": self.clause,
        }

    def __str__(self) -> str:
        return f"[{self.check}/{self.code}] {self.message}"


@dataclass(frozen=True, slots=True)
class HaltStep:
    """One step of the halt protocol and how it went."""

    step: str
    ok: bool
    detail: str = ""


class Decision(NamedTuple):
    """The gate's answer. Execute ``function`` only when ``allowed`` is True.

    An immutable named tuple (made in one C call on the gate's hot path; a frozen dataclass
    costs a setter call per field). Build one by keyword; ``decision._replace(...)`` copies it
    with fields changed.

    Attributes:
        allowed: True only when both checks passed.
        function: The function proposed, when the proposal named a known one.
        reasons: Why it was rejected (empty when allowed).
        sequence: Strictly increasing per gate (and per audit log).
        spec: The spec enforced (id, version, canonical hash).
        certificate_sha256: The proof certificate's hash (None for an unverified gate).
        halt: The halt protocol's steps, when this rejection ran it.
        time: When the decision was made (gate clock).
        notes: For an allowed halt function in a state the gate could not accept: what was
            wrong with the state (the halt protocol ran too).
    """

    allowed: bool
    function: str | None
    reasons: tuple[Reason, ...]
    sequence: int
    spec: SpecRef
    certificate_sha256: str | None
    halt: tuple[HaltStep, ...] = ()
    time: float = 0.0
    notes: tuple[Reason, ...] = ()

    @property
    def reason(self) -> str:
        """All reasons as one line ("" when allowed)."""
        return "; ".join(str(r) for r in self.reasons)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form (as written to the audit log)."""
        out: dict[str, Any] = {
            "allowed": self.allowed,
            "function": self.function,
            "reasons": [r.to_json() for r in self.reasons],
            "halt": [{"step": h.step, "ok": h.ok, "detail": h.detail} for h in self.halt],
        }
        if self.notes:
            out["notes"] = [r.to_json() for r in self.notes]
        return out


_new, _tuple = object.__new__, tuple.__new__


def make_decision(
    allowed: bool,
    function: str | None,
    reasons: tuple[Reason, ...],
    sequence: int,
    spec: SpecRef,
    certificate_sha256: str | None,
    halt: tuple[HaltStep, ...],
    time: float,
    notes: tuple[Reason, ...],
) -> Decision:
    """``Decision(...)`` with every field given, in order: the same value, made faster.

    Example:
        >>> ref = SpecRef("x-v1", "1.0.0", "0" * 64)
        >>> make_decision(True, "E_STOP", (), 1, ref, None, (), 0.0, ()) == Decision(
        ...     allowed=True, function="E_STOP", reasons=(), sequence=1, spec=ref,
        ...     certificate_sha256=None)
        True
    """
    return _tuple(
        Decision,
        (allowed, function, reasons, sequence, spec, certificate_sha256, halt, time, notes),
    )


_REASON_SET = tuple(
    getattr(Reason, name).__set__ for name in ("check", "code", "message", "clause")
)


def make_reason(check: Check, code: str, message: str, clause: str | None) -> Reason:
    """``Reason(check, code, message, clause)`` for a ``check`` that is a :class:`Check`.

    The same value, made faster (no setattr per field, no conversion to check).

    Example:
        >>> make_reason(Check.GUARD, "precondition-false", "m", "c") == Reason(
        ...     Check.GUARD, "precondition-false", "m", "c")
        True
    """
    if type(check) is not Check:
        return Reason(check, code, message, clause)
    r = _new(Reason)
    s_check, s_code, s_message, s_clause = _REASON_SET
    s_check(r, check)
    s_code(r, code)
    s_message(r, message)
    s_clause(r, clause)
    return r


class Verdict(NamedTuple):
    """What the checks found: the function, the reasons, the state to record, the valid copy."""

    function: str | None
    reasons: tuple[Reason, ...]
    state: object
    valid: dict[str, Any] | None
    notes: tuple[Reason, ...] = ()
    halts: bool = True  # False: a world-moved rejection (nothing executes, nothing halts)


def safe_text(value: object) -> str:
    """``str(value)``, or a note that it cannot be printed; never raises."""
    try:
        return str(value)[:2000]
    except Exception:
        return f"<unprintable {type(value).__name__}>"
