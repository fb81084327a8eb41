"""Mutation records: a mutant, its judged result, the report and the stored artefact."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import Field, model_validator

from medvla_safety.artefact import Artefact
from medvla_safety.runtime.spec.ref import SpecRef

Status = Literal["killed", "survived", "unknown", "invalid", "equivalent"]
STATUSES: tuple[Status, ...] = ("killed", "survived", "unknown", "invalid", "equivalent")
JUDGED: tuple[Status, ...] = ("killed", "survived", "unknown")
"""The statuses that count towards the score (invalid and equivalent mutants do not)."""
Category = Literal["design", "requirement", "assumption", "identical"]
CATEGORIES: tuple[Category, ...] = ("design", "requirement", "assumption", "identical")


def score_of(counts: Mapping[str, int]) -> float | None:
    """Killed / (killed + survived + unknown); None when no mutant was judged."""
    judged = sum(counts.get(s, 0) for s in JUDGED)
    return counts.get("killed", 0) / judged if judged else None


@dataclass(frozen=True)
class Mutant:
    """One mutated spec document.

    Attributes:
        id: A stable id, e.g. ``drop-clause:INSERT.requires[3]``.
        operator: The kind of change.
        description: What changed, for people.
        doc: The mutated document.
    """

    id: str
    operator: str
    description: str
    doc: dict[str, Any]


@dataclass(frozen=True)
class MutantResult:
    """How one mutant fared."""

    id: str
    operator: str
    description: str
    status: Status
    killed_by: tuple[str, ...] = ()
    detail: str = ""
    seconds: float = 0.0
    category: Category = "design"
    change: str = ""
    equivalence: dict[str, Any] | None = None
    cpu_seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return dataclasses.asdict(self)


@dataclass(frozen=True, kw_only=True)
class MutationReport:
    """Every mutant's fate and the mutation score."""

    spec: SpecRef
    results: tuple[MutantResult, ...]
    seconds: float
    seed: int = 0
    original: dict[str, Any] = dataclasses.field(default_factory=dict)
    """How the original spec proved: its verdict and the lemmas equivalence proofs used."""
    killers: str = "all"
    """``all``: ``killed_by`` lists every property a shallow search refutes; ``first``: one."""

    def count(self, status: Status, category: Category | None = "design") -> int:
        """How many mutants (of ``category``; None: all) ended with ``status``."""
        return sum(
            r.status == status and (category is None or r.category == category)
            for r in self.results
        )

    def category_counts(self) -> dict[str, dict[str, int]]:
        """Each category's count of each status."""
        return {c: {s: self.count(s, c) for s in STATUSES} for c in CATEGORIES}

    @property
    def score(self) -> float:
        """Killed / (killed + survived + unknown) over the non-equivalent design mutants."""
        score = score_of({s: self.count(s) for s in STATUSES})
        return 1.0 if score is None else score

    @property
    def raw_score(self) -> float:
        """Killed / every mutant that loads (the score before equivalence and categories)."""
        loaded = [r for r in self.results if r.status != "invalid"]
        return sum(r.status == "killed" for r in loaded) / len(loaded) if loaded else 1.0

    @property
    def restrictive(self) -> int:
        """Surviving design mutants that only make guards stricter (tighter guards)."""
        return sum(
            r.status == "survived" and r.category == "design" and r.change == "tighter guard"
            for r in self.results
        )

    @property
    def adjusted_score(self) -> float:
        """The score without the design survivors that only make guards stricter."""
        judged = self.count("killed") + self.count("survived") + self.count("unknown")
        judged -= self.restrictive
        return self.count("killed") / judged if judged else 1.0

    @property
    def survivors(self) -> list[MutantResult]:
        """The mutants no property caught."""
        return [r for r in self.results if r.status == "survived"]

    def to_json(self) -> dict[str, Any]:
        """The ``mutation.json`` document (checked against :class:`MutationArtefact`)."""
        return self.artefact().model_dump(mode="json")

    def artefact(self) -> MutationArtefact:
        """This report as the typed ``mutation.json`` artefact."""
        categories = self.category_counts()
        return MutationArtefact.model_validate(
            {
                "spec": self.spec.to_json(),
                "score": round(self.score, 4),
                "adjusted_score": round(self.adjusted_score, 4),
                "stricter_survivors": self.restrictive,
                "counts": {s: self.count(s, None) for s in STATUSES},
                "seconds": round(self.seconds, 3),
                "results": [r.to_json() for r in self.results],
                "raw_score": round(self.raw_score, 4),
                "seed": self.seed,
                "categories": categories,
                "equivalent": self.count("equivalent", None),
                "non_equivalent": sum(
                    categories["design"][s] for s in ("killed", "survived", "unknown")
                ),
                "requirement_only": sum(
                    categories["requirement"][s] for s in ("killed", "survived", "unknown")
                ),
                "assumption_only": sum(
                    categories["assumption"][s] for s in ("killed", "survived", "unknown")
                ),
                "original": self.original,
                "cpu_seconds": round(sum(r.cpu_seconds for r in self.results), 3),
                "killers": self.killers,
            }
        )


class MutantEntry(Artefact):
    """One mutant's fate (``results[i]`` in ``mutation.json``)."""

    id: str = ""
    operator: str = "?"
    description: str = ""
    status: str = ""
    killed_by: list[str] = Field(default_factory=list)
    detail: str = ""
    seconds: float = 0.0
    category: str = "design"
    """``design``, ``requirement``, ``assumption`` or ``identical`` (older files: design)."""
    change: str = ""
    """What the mutant changes: ``looser guard``, ``dropped effect``, ``weakened requirement``…"""
    equivalence: dict[str, Any] | None = None
    """The equivalence proof (queries and verdict) when one was attempted."""
    cpu_seconds: float = 0.0
    """CPU time the worker spent on this mutant (``seconds`` is wall time, which load inflates)."""

    @property
    def review(self) -> bool:
        """True when the analysis flags this mutant for a person to review."""
        return "review" in self.detail.lower()


class MutationArtefact(Artefact):
    """A mutation analysis as written to ``mutation.json``; the CLI and the report read it.

    ``counts`` is recomputed from the results when a file lacks it, so every reader sees the
    same figures.

    Example:
        >>> art = MutationArtefact.model_validate(
        ...     {"spec": {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64},
        ...      "results": [{"operator": "flip", "status": "killed"}]})
        >>> art.counts["killed"], art.by_operator()["flip"]["score"]
        (1, 1.0)
    """

    spec: SpecRef
    score: float | None = None
    adjusted_score: float | None = None
    stricter_survivors: int | None = None
    counts: dict[str, int] = Field(default_factory=dict)
    seconds: float = 0.0
    results: list[MutantEntry] = Field(default_factory=list)
    raw_score: float | None = None
    """Killed / every mutant that loads, before equivalence and categories (issue 12)."""
    seed: int | None = None
    """The solver seed of every proof and equivalence query (None: an older file)."""
    categories: dict[str, dict[str, int]] = Field(default_factory=dict)
    """Each category's (design, requirement, assumption, identical) count of each status."""
    equivalent: int | None = None
    """Mutants proved equivalent (excluded from the score, each with its proof)."""
    non_equivalent: int | None = None
    """Non-equivalent design mutants judged: the score's denominator."""
    requirement_only: int | None = None
    """Mutants that change only constants the properties read (reported apart)."""
    assumption_only: int | None = None
    """Mutants that change only the world assumptions (reported apart)."""
    original: dict[str, Any] = Field(default_factory=dict)
    """The original spec's proof verdict and the lemmas the equivalence proofs used."""
    cpu_seconds: float | None = None
    """CPU time of all the workers' judging (the original's proof in the parent aside)."""
    killers: str | None = None
    """``all`` (each killed mutant lists every property a shallow search refutes), ``first``
    (only the first: per-property kills are not counted) or None (an older file: all)."""

    @model_validator(mode="before")
    @classmethod
    def _counted(cls, data: Any) -> Any:
        if isinstance(data, dict) and not data.get("counts"):
            statuses = [r.get("status") for r in data.get("results") or [] if isinstance(r, dict)]
            data = {**data, "counts": {s: statuses.count(s) for s in STATUSES}}
        return data

    def with_status(self, *statuses: str) -> list[MutantEntry]:
        """The mutants that ended with one of ``statuses``, in order."""
        return [r for r in self.results if r.status in statuses]

    def by_operator(self) -> dict[str, dict[str, Any]]:
        """Per operator (in order of appearance): each status's count, the total and the score."""
        table: dict[str, dict[str, int]] = {}
        for r in self.results:
            row = table.setdefault(r.operator, dict.fromkeys(STATUSES, 0))
            row[r.status] = row.get(r.status, 0) + 1
        return {
            op: {**row, "total": sum(row.values()), "score": score_of(row)}
            for op, row in table.items()
        }


# ---- expression mutations -------------------------------------------------------------------
