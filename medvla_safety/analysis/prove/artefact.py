"""The ``proof.json`` artefact as a pydantic model: the writer and every reader share it.

:class:`ProofArtefact` is what :meth:`~medvla_safety.analysis.prove.results.ProofReport.to_json`
writes
(``prove --format json``) and what the safety report reads; the verdict counts and which
results are well-formedness checks are said once, as properties.

Example:
    >>> art = ProofArtefact.model_validate(
    ...     {"spec": {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64}, "solver": "z3",
    ...      "seed": 0, "timeout_ms": 1, "k_max": 1, "bmc_depth": 1, "seconds": 0.1,
    ...      "created": "2026-01-01T00:00:00+00:00", "tool_version": "0",
    ...      "verdict": "PROVED", "results": [{"id": "wf:x", "verdict": "PROVED"}]})
    >>> art.counts, art.results[0].wf
    ({'PROVED': 1, 'REFUTED': 0, 'UNKNOWN': 0}, True)
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from typing import Any

from pydantic import ConfigDict, Field

from medvla_safety.analysis.prove.results import ProofRun, PropertyVerdict, Verdict, assumptions_of
from medvla_safety.artefact import Artefact

__all__ = ["ProofArtefact", "ProofResultEntry", "verdict_counts"]


def verdict_counts(verdicts: Iterable[str]) -> dict[str, int]:
    """How many of each verdict (PROVED, REFUTED, UNKNOWN, in that order)."""
    counts = Counter(str(v) for v in verdicts)
    return {v.value: counts.get(v.value, 0) for v in Verdict}


class ProofResultEntry(Artefact, PropertyVerdict):
    """One property's or well-formedness check's verdict (``results[i]`` in ``proof.json``).

    The :class:`PropertyVerdict` the certificate shares, with the evidence for people.
    """

    model_config = ConfigDict(extra="allow", frozen=True)

    kind: str = ""
    verdict: Verdict = Verdict.UNKNOWN
    message: str = ""
    trace: dict[str, Any] | None = None
    witnesses: dict[str, Any] = Field(default_factory=dict)
    depth: int | None = None
    reason_unknown: str | None = None
    hazards: list[str] = Field(default_factory=list)
    requirement: str | None = None
    rational_only: bool = False

    @property
    def wf(self) -> bool:
        """True for a built-in well-formedness check (``wf:…``), not a spec property."""
        return self.id.startswith("wf:")

    @property
    def assumptions(self) -> tuple[str, ...]:
        """The assumptions and environment rules the proof took on trust."""
        return assumptions_of(self.core)


class ProofArtefact(Artefact, ProofRun):
    """A whole proof run as written to ``proof.json``: the run's record, then its verdicts."""

    model_config = ConfigDict(extra="allow", frozen=True)

    verdict: Verdict = Verdict.UNKNOWN
    exit_code: int | None = None
    results: list[ProofResultEntry] = Field(default_factory=list)

    @property
    def counts(self) -> dict[str, int]:
        """How many results have each verdict."""
        return verdict_counts(r.verdict for r in self.results)

    def verdicts(self) -> dict[str, Verdict]:
        """Each result's verdict by its id."""
        return {r.id: r.verdict for r in self.results}
