"""Proof results: honest verdicts, readable traces, and the report of a whole run.

:class:`ProofRun` is the one record of how a run was made (spec, solver, seed, options, time,
tool version): the :class:`ProofReport` holds it, and the two files written from a report
derive from it rather than restating it: ``proof.json``
(:class:`~medvla_safety.analysis.prove.artefact.ProofArtefact`) and the certificate
(:class:`~medvla_safety.analysis.prove.certificate.Certificate`) are both :class:`ProofRun`
subclasses. Likewise each verdict is one :class:`PropertyVerdict` in both files, and each part
of a proof one :class:`~medvla_safety.analysis.prove.part.ProofPart`, built by the prover and
written and read as is.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from fractions import Fraction
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, field_serializer

from medvla_safety.analysis.prove.part import ProofPart
from medvla_safety.runtime.expr.text import format_value
from medvla_safety.runtime.spec.ref import SpecRef

if TYPE_CHECKING:
    from medvla_safety.analysis.prove.artefact import ProofArtefact
    from medvla_safety.analysis.prove.recheck import Recheck

__all__ = [
    "ProofPart",
    "ProofReport",
    "ProofRun",
    "PropertyResult",
    "PropertyVerdict",
    "Trace",
    "TraceStep",
    "Verdict",
    "assumptions_of",
    "plain_value",
]


class Verdict(StrEnum):
    """The only three answers a proof gives. UNKNOWN is never reported as proven."""

    PROVED = "PROVED"
    REFUTED = "REFUTED"
    UNKNOWN = "UNKNOWN"


def plain_value(value: object) -> object:
    """A trace value for JSON: exact rationals become floats when exact, else strings."""
    if isinstance(value, Fraction):
        if value.denominator == 1:
            return float(value.numerator)
        as_float = float(value)
        return as_float if Fraction(as_float) == value else format_value(value)
    return value


def assumptions_of(core: Iterable[str]) -> tuple[str, ...]:
    """The assumptions (``assume:…``) and environment rules (``env:…``) among a proof's core."""
    return tuple(str(c) for c in core if str(c).startswith(("assume:", "env:")))


@dataclass(frozen=True)
class TraceStep:
    """One decision state of a trace and the action taken from it.

    Attributes:
        index: Position in the trace (0 is an initial state for BMC traces).
        state: Every variable's value, hidden ones included.
        action: The function (or ``operator:NAME``) taken from this state; None at the end.
    """

    index: int
    state: Mapping[str, object]
    action: str | None = None


@dataclass(frozen=True)
class Trace:
    """A sequence of states and actions: a counterexample or a witness.

    Attributes:
        kind: ``counterexample`` or ``witness``.
        steps: The states, in order.
        from_init: True when the first state is an initial state (a real run); False for a
            counterexample to induction that starts in an arbitrary state.
        explanation: Lines saying what fails (or holds) where, for people.
        hidden: Names of hidden (ground-truth) variables, marked in tables.
        rational_only: The gate-visible values are exact rationals no float equals, and no
            float state next to them violates the property: the violation exists over the
            rationals only (the runtime gate, fed floats, does not meet it here).
    """

    kind: str
    steps: tuple[TraceStep, ...]
    from_init: bool = True
    explanation: tuple[str, ...] = ()
    hidden: tuple[str, ...] = ()
    rational_only: bool = False

    @property
    def actions(self) -> tuple[str, ...]:
        """The actions taken, in order."""
        return tuple(s.action for s in self.steps if s.action is not None)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form (exact values written as decimals or ``(p / q)``)."""
        return {
            "kind": self.kind,
            "from_init": self.from_init,
            "explanation": list(self.explanation),
            "hidden": list(self.hidden),
            "rational_only": self.rational_only,
            "steps": [
                {
                    "index": s.index,
                    "state": {k: plain_value(v) for k, v in s.state.items()},
                    "action": s.action,
                }
                for s in self.steps
            ],
        }

    def to_text(self) -> str:
        """A table a person can read: one column per state, changed values marked ``*``."""
        if not self.steps:
            return "(empty trace)"
        names = list(self.steps[0].state)
        header = ["variable"] + [f"s{s.index}" for s in self.steps]
        rows = [header]
        for name in names:
            label = f"{name} (hidden)" if name in self.hidden else name
            row = [label]
            prev: object = None
            for i, s in enumerate(self.steps):
                v = s.state.get(name)
                cell = format_value(v) if not isinstance(v, str) else str(v)
                if i > 0 and v != prev:
                    cell += " *"
                row.append(cell)
                prev = v
            rows.append(row)
        rows.append(["action →"] + [s.action or "" for s in self.steps])
        widths = [max(len(r[c]) for r in rows) for c in range(len(header))]
        lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)) for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        note = (
            ["over the rationals only: no float state next to this one violates the property"]
            if self.rational_only
            else []
        )
        return "\n".join([*lines, *self.explanation, *note])


@dataclass(frozen=True)
class PropertyResult:
    """The verdict on one property, with the evidence.

    Attributes:
        id: The property id (built-in well-formedness checks start with ``wf:``).
        kind: The property kind.
        verdict: PROVED, REFUTED or UNKNOWN.
        message: One line for people.
        trace: The counterexample (REFUTED) or witness (reachability), if any.
        witnesses: Per-function witnesses (``live`` properties).
        core: The named parts of the spec the proof relied on (guard clauses, environment
            rules, assumptions, lemmas), from the solver's unsat core.
        k: The induction depth that proved it.
        depth: The unrolling depth searched.
        seconds: Wall time spent on this property.
        reason_unknown: The solver's reason, for UNKNOWN.
        hazards: Hazards this property addresses.
        requirement: The requirement it checks.
        parts: For PROVED results, how each part was proved (the certify step's hints).
        rational_only: For REFUTED results, the counterexample needs values no float has
            (it exists over the rationals only; the runtime gate, fed floats, never meets it).
    """

    id: str
    kind: str
    verdict: Verdict
    message: str
    trace: Trace | None = None
    witnesses: Mapping[str, Trace] = field(default_factory=dict)
    core: tuple[str, ...] = ()
    k: int | None = None
    depth: int | None = None
    seconds: float = 0.0
    reason_unknown: str | None = None
    hazards: tuple[str, ...] = ()
    requirement: str | None = None
    parts: tuple[ProofPart, ...] = ()
    rational_only: bool = False

    @property
    def assumptions(self) -> tuple[str, ...]:
        """The assumptions (``assume:…``) and environment rules (``env:…``) the proof used."""
        return assumptions_of(self.core)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "id": self.id,
            "kind": self.kind,
            "verdict": self.verdict.value,
            "message": self.message,
            "trace": self.trace.to_json() if self.trace else None,
            "witnesses": {k: v.to_json() for k, v in self.witnesses.items()},
            "core": list(self.core),
            "k": self.k,
            "depth": self.depth,
            "seconds": round(self.seconds, 6),
            "reason_unknown": self.reason_unknown,
            "hazards": list(self.hazards),
            "requirement": self.requirement,
            "rational_only": self.rational_only,
            "parts": [p.model_dump(mode="json") for p in self.parts],
        }


class ProofRun(BaseModel):
    """How one proof run was made: the record its report, JSON artefact and certificate share.

    Attributes:
        spec: The exact spec proved.
        solver: The solver and its version.
        seed: The solver's seed.
        timeout_ms: The per-query timeout.
        k_max: The largest induction depth tried.
        bmc_depth: The deepest unrolling searched for counterexamples.
        seconds: Wall time of the run.
        created: When it ran (ISO 8601, UTC).
        tool_version: This package's version.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    spec: SpecRef
    solver: str
    seed: int
    timeout_ms: int
    k_max: int
    bmc_depth: int
    seconds: float
    created: str
    tool_version: str

    def run(self) -> ProofRun:
        """Just the run's record (of a subclass: the artefact's or certificate's header)."""
        return ProofRun.model_validate(self.model_dump(include=set(ProofRun.model_fields)))


class PropertyVerdict(BaseModel):
    """One verdict as the files of a run write it: what ``proof.json`` and the certificate share.

    Attributes:
        id: The property id (``wf:…`` for a built-in well-formedness check).
        kind: The property kind.
        verdict: PROVED, REFUTED or UNKNOWN.
        k: The induction depth that proved it.
        seconds: Wall time spent on it.
        core: The named parts of the spec the proof relied on.
        parts: For PROVED verdicts, how each part was proved (:class:`ProofPart`, the record
            the prover built; empty in files written before ``proof.json`` carried them).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    id: str
    kind: str
    verdict: Verdict
    k: int | None = None
    seconds: float = 0.0
    core: list[str] = Field(default_factory=list)
    parts: list[ProofPart] = Field(default_factory=list)

    @field_serializer("verdict")
    def _verdict_text(self, verdict: Verdict | str) -> str:
        """The verdict's text (also of a copy whose verdict was set as text)."""
        return str(verdict)


@dataclass(frozen=True, kw_only=True)
class ProofReport:
    """Every verdict of one proof run, and how it was obtained (:attr:`run`)."""

    run: ProofRun
    results: tuple[PropertyResult, ...]
    recheck: Recheck | None = None
    """What the cvc5 re-check of this run found (None: the run was not re-checked)."""

    @property
    def spec(self) -> SpecRef:
        """The exact spec proved (``run.spec``)."""
        return self.run.spec

    @property
    def solver(self) -> str:
        """The solver and its version (``run.solver``)."""
        return self.run.solver

    @property
    def seed(self) -> int:
        """The solver's seed (``run.seed``)."""
        return self.run.seed

    @property
    def seconds(self) -> float:
        """Wall time of the run (``run.seconds``)."""
        return self.run.seconds

    @property
    def created(self) -> str:
        """When it ran (``run.created``)."""
        return self.run.created

    @property
    def verdict(self) -> Verdict:
        """REFUTED if any is refuted, else UNKNOWN if any is unknown, else PROVED."""
        verdicts = {r.verdict for r in self.results}
        if Verdict.REFUTED in verdicts:
            return Verdict.REFUTED
        if Verdict.UNKNOWN in verdicts:
            return Verdict.UNKNOWN
        return Verdict.PROVED

    @property
    def exit_code(self) -> int:
        """0 all proved, 1 any refuted, 2 any unknown (and none refuted)."""
        return {Verdict.PROVED: 0, Verdict.REFUTED: 1, Verdict.UNKNOWN: 2}[self.verdict]

    def result(self, property_id: str) -> PropertyResult:
        """The result for one property id."""
        for r in self.results:
            if r.id == property_id:
                return r
        raise KeyError(property_id)

    def to_json(self) -> dict[str, Any]:
        """The ``proof.json`` document (checked against its typed artefact)."""
        return self.artefact().model_dump(mode="json")

    def artefact(self) -> ProofArtefact:
        """This report as the typed ``proof.json`` artefact."""
        from medvla_safety.analysis.prove.artefact import ProofArtefact

        return ProofArtefact.model_validate(self._json())

    def _json(self) -> dict[str, Any]:
        return {
            **self.run.model_dump(mode="json"),
            "seconds": round(self.seconds, 6),
            "verdict": self.verdict.value,
            "exit_code": self.exit_code,
            "results": [r.to_json() for r in self.results],
        }
