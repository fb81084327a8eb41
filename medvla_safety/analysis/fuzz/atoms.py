"""Guard conditions ("atoms") and their coverage.

An atom is a condition inside a guard that is not itself a conjunction or a named
definition: ``exposure <= exposure_hi``, ``camera_ok``, ``not estop_latched``. Coverage counts,
for every atom, whether a campaign has seen it both true and false.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from medvla_safety.runtime.expr.compile import compile_predicate
from medvla_safety.runtime.expr.nodes import Expr, Lit
from medvla_safety.runtime.expr.reference import conjuncts, reads
from medvla_safety.runtime.expr.text import to_text
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["Atom", "Coverage", "guard_atoms"]


@dataclass(frozen=True)
class Atom:
    """One guard condition.

    Attributes:
        text: The condition, as the spec writes it (the key coverage is counted by).
        expr: The typed condition.
        sites: Where it occurs: ``FUNCTION.clause[/definition]``.
        variables: The state variables it reads.
    """

    text: str
    expr: Expr
    sites: tuple[str, ...]
    variables: frozenset[str]


def guard_atoms(spec: Spec) -> list[Atom]:
    """Every distinct atom of every function's guard, in declaration order."""
    found: dict[str, tuple[Expr, list[str]]] = {}
    for fname, action in spec.functions.items():
        for clause in action.clauses:
            for leaf, path in conjuncts(clause.expr):
                if isinstance(leaf, Lit):  # constant conditions are not atoms
                    continue
                text = to_text(leaf)
                inner = [p for p in path if p != clause.id]
                site = f"{fname}.{clause.id}" + (f"/{'/'.join(inner)}" if inner else "")
                entry = found.setdefault(text, (leaf, []))
                if site not in entry[1]:
                    entry[1].append(site)
    out = []
    for text, (expr, sites) in found.items():
        out.append(Atom(text, expr, tuple(sites), frozenset(reads(expr))))
    return out


@dataclass
class Coverage:
    """Which atoms have been seen true and false."""

    atoms: list[Atom]
    seen: dict[str, set[bool]] = field(default_factory=dict)
    _compiled: list[tuple[str, Callable[[Mapping[str, Any]], bool]]] = field(
        default_factory=list, repr=False
    )

    def __post_init__(self) -> None:
        self._compiled = [(a.text, compile_predicate(a.expr, "atom")) for a in self.atoms]
        for a in self.atoms:
            self.seen.setdefault(a.text, set())

    @property
    def complete(self) -> bool:
        """True when every atom has been seen both ways."""
        return all(len(v) == 2 for v in self.seen.values())

    def observe(self, state: Mapping[str, Any]) -> None:
        """Record the atoms' values in a valid state."""
        for text, fn in self._compiled:
            seen = self.seen[text]
            if len(seen) < 2:
                seen.add(bool(fn(state)))

    def merge(self, other: Mapping[str, list[bool]] | Coverage) -> None:
        """Add another campaign's coverage."""
        items = other.seen.items() if isinstance(other, Coverage) else other.items()
        for text, values in items:
            self.seen.setdefault(text, set()).update(values)

    def uncovered(self) -> list[tuple[Atom, bool]]:
        """(atom, value) pairs not seen yet."""
        return [(a, v) for a in self.atoms for v in (True, False) if v not in self.seen[a.text]]

    @property
    def ratio(self) -> float:
        """The fraction of (atom, value) pairs seen."""
        total = 2 * len(self.atoms)
        return sum(len(v) for v in self.seen.values()) / total if total else 1.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "ratio": round(self.ratio, 4),
            "atoms": [
                {
                    "condition": a.text,
                    "sites": list(a.sites),
                    "seen_true": True in self.seen[a.text],
                    "seen_false": False in self.seen[a.text],
                }
                for a in self.atoms
            ],
        }
