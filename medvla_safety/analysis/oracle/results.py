"""The oracle's verdicts: an outcome per property, with its witness or counterexample."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from fractions import Fraction

from medvla_safety.runtime.expr.nodes import Value
from medvla_safety.runtime.expr.text import format_value

__all__ = ["OracleReport", "OracleResult", "OracleStep", "Outcome"]


class Outcome(StrEnum):
    """The oracle's answer for one property."""

    HOLDS = "holds"
    VIOLATED = "violated"
    UNSUPPORTED = "unsupported"


@dataclass(frozen=True)
class OracleStep:
    """One state of a path and the action taken from it (None at the end)."""

    state: Mapping[str, Value]
    action: str | None = None


@dataclass(frozen=True)
class OracleResult:
    """The oracle's answer for one property or well-formedness check.

    Attributes:
        id: The property id (``wf:…`` for the built-in checks).
        kind: The property kind (``well-formed`` for the checks).
        outcome: holds, violated, or unsupported (``reason`` says why).
        reason: One line for people.
        path: For *violated* (and for a *holds* of an existence property): the states, from
            an initial state unless ``from_init`` is False, with the action taken from each.
        from_init: The path starts in an initial state.
        authoritative: The answer is exact. False only on a grid (real variables): then a
            *violated* answer of a safety property and a *holds* of an existence property are
            still exact (the path is a real one), the other answer may be wrong.
    """

    id: str
    kind: str
    outcome: Outcome
    reason: str
    path: tuple[OracleStep, ...] = ()
    from_init: bool = True
    authoritative: bool = True

    def to_text(self) -> str:
        """The answer and its path, one state a line."""
        grid = "" if self.authoritative else " (on a grid: not exact)"
        lines = [f"{self.id} ({self.kind}): {self.outcome.value}{grid}: {self.reason}"]
        for i, step in enumerate(self.path):
            vals = ", ".join(f"{k}={format_value(v)}" for k, v in step.state.items())
            act = f"  --{step.action}-->" if step.action else ""
            lines.append(f"  {i}: {vals}{act}")
        return "\n".join(lines)


@dataclass(frozen=True)
class OracleReport:
    """Every answer of one oracle run.

    Attributes:
        results: One per property, then the well-formedness checks.
        exact: Every domain was enumerated completely (no real read on a grid).
        states: The reachable states explored (0 when exploration was not possible).
        grid: The real variables read on a grid, with their grid points.
        reason: Why nothing could be decided, when exploration failed.
    """

    results: tuple[OracleResult, ...]
    exact: bool
    states: int
    grid: Mapping[str, tuple[Fraction, ...]] = field(default_factory=dict)
    reason: str | None = None

    def result(self, property_id: str) -> OracleResult:
        """The answer for ``property_id``.

        Raises:
            KeyError: No such property.
        """
        for r in self.results:
            if r.id == property_id:
                return r
        raise KeyError(property_id)
