"""Differential testing: the prover, the cvc5 re-check and the explicit-state oracle agree.

:func:`compare` runs all three on one spec and returns every disagreement:

- ``false-proved``: the prover says PROVED and the oracle found a real violating path (for
  ``wf:world-moved-keeps-invariants`` and ``wf:reset-keeps-invariants``: a run with re-asks
  or resets that breaks a property the prover proved);
- ``certify-rejects``: the prover says PROVED and cvc5 does not re-check an obligation of it;
- ``bad-counterexample``: the prover says REFUTED with a trace the oracle finds is not a real
  path of the model, or along which the property holds;
- ``false-refuted``: the prover says an existence property (reachable, live, an initial
  state, consistent assumptions) is REFUTED and the oracle found a witness.

UNKNOWN verdicts, cvc5 ``unknown`` answers (timeouts) and *unsupported* oracle answers are
never disagreements.
:func:`known_bug` names a disagreement that a known, open issue explains.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from medvla_safety.analysis.oracle import (
    Confirmation,
    OracleReport,
    OracleStep,
    Outcome,
    check_spec,
    confirm_trace,
)
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["Comparison", "Disagreement", "compare", "known_bug"]

EXISTENCE = ("reachable", "live", "wf:init-satisfiable", "wf:assumptions-consistent")


@dataclass(frozen=True)
class Disagreement:
    """One property on which the three witnesses disagree.

    Attributes:
        kind: ``false-proved``, ``certify-rejects``, ``bad-counterexample`` or
            ``false-refuted``.
        property_id: The property (or ``wf:`` check).
        property_kind: Its kind.
        prover: The prover's verdict and message.
        oracle: The oracle's outcome and reason (with its path, as text).
        certify: cvc5's failing obligations, if any.
        path: The oracle's path (a violation, or a witness).
    """

    kind: str
    property_id: str
    property_kind: str
    prover: str
    oracle: str
    certify: tuple[str, ...] = ()
    path: tuple[OracleStep, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready record."""
        return {
            "kind": self.kind,
            "property": self.property_id,
            "property_kind": self.property_kind,
            "prover": self.prover,
            "oracle": self.oracle,
            "certify": list(self.certify),
        }


@dataclass(frozen=True)
class Comparison:
    """The three witnesses on one spec.

    Attributes:
        disagreements: Every disagreement found.
        verdicts: Property id -> the prover's verdict.
        outcomes: Property id -> the oracle's outcome (``unsupported`` included).
        oracle: The oracle's report.
        obligations: How many obligations cvc5 answered.
        notes: What was left undecided: cvc5 ``unknown`` answers (timeouts), which are
            no disagreement.
    """

    disagreements: tuple[Disagreement, ...]
    verdicts: Mapping[str, str]
    outcomes: Mapping[str, str]
    oracle: OracleReport
    obligations: int = 0
    notes: tuple[str, ...] = field(default_factory=tuple)


def compare(spec: Spec, *, certify_proofs: bool = True, timeout_ms: int = 5000) -> Comparison:
    """Prove ``spec``, re-check it with cvc5 and decide it with the oracle; compare.

    Args:
        spec: A loaded spec.
        certify_proofs: Also re-check every PROVED verdict with cvc5.
        timeout_ms: The per-query limit of both solvers.

    Returns:
        A :class:`Comparison`.
    """
    from medvla_safety.analysis.prove import Verdict, prove
    from medvla_safety.analysis.prove.solver import SolverOptions

    report = prove(spec, SolverOptions(timeout_ms=timeout_ms))
    # the re-ask and reset checks claim the properties the prover proved survive those steps
    oracle = check_spec(spec, kept={r.id for r in report.results if r.verdict is Verdict.PROVED})
    by_id = {r.id: r for r in oracle.results}
    out: list[Disagreement] = []
    for r in report.results:
        o = by_id.get(r.id)
        prover_text = f"{r.verdict.value}: {r.message}"
        if o is None or o.outcome is Outcome.UNSUPPORTED:
            continue
        oracle_text = o.to_text()
        existence = r.kind in EXISTENCE or r.id in EXISTENCE
        if r.verdict is Verdict.PROVED and o.outcome is Outcome.VIOLATED and o.authoritative:
            out.append(
                Disagreement("false-proved", r.id, r.kind, prover_text, oracle_text, path=o.path)
            )
        elif r.verdict is Verdict.REFUTED and existence:
            if o.outcome is Outcome.HOLDS and o.path:
                out.append(
                    Disagreement(
                        "false-refuted", r.id, r.kind, prover_text, oracle_text, path=o.path
                    )
                )
        elif r.verdict is Verdict.REFUTED and r.trace is not None:
            steps = [(s.state, s.action) for s in r.trace.steps]
            got, why = confirm_trace(spec, r.id, steps, from_init=r.trace.from_init)
            if got is Confirmation.INVALID:
                out.append(
                    Disagreement(
                        "bad-counterexample",
                        r.id,
                        r.kind,
                        f"{prover_text}\n{r.trace.to_text()}",
                        f"{why}\n{oracle_text}",
                    )
                )
    answered = 0
    notes: list[str] = []
    if certify_proofs and any(r.verdict is Verdict.PROVED for r in report.results):
        from medvla_safety.analysis.certify import certify
        from medvla_safety.analysis.prove.certificate import Certificate

        checked = certify(Certificate.from_report(report), spec, timeout_ms=timeout_ms)
        answered = len(checked.answers)
        failed: dict[str, list[str]] = {}
        for a in checked.failed:
            if a.answer == "unknown":  # a timeout (load-dependent): undecided, no answer
                notes.append(f"cvc5 unknown: {a.obligation.id}")
                continue
            failed.setdefault(a.obligation.property_id, []).append(
                f"{a.obligation.id}: {a.answer} (expected {a.obligation.expect})"
            )
        for r in report.results:
            if r.verdict is Verdict.PROVED and r.id in failed:
                o = by_id.get(r.id)
                out.append(
                    Disagreement(
                        "certify-rejects",
                        r.id,
                        r.kind,
                        f"PROVED: {r.message}",
                        o.to_text() if o is not None else "(not decided)",
                        tuple(failed[r.id]),
                        o.path if o is not None else (),
                    )
                )
    return Comparison(
        tuple(out),
        {r.id: r.verdict.value for r in report.results},
        {o.id: o.outcome.value for o in oracle.results},
        oracle,
        answered,
        tuple(notes),
    )


def known_bug(spec: Spec, d: Disagreement) -> str | None:
    """The open issue that explains ``d``, or None for a new disagreement.

    None today: every cause the campaign found is fixed, each pinned by a regression spec
    under ``tests/prove/regressions/`` (issue 21 items 1 and 8, the ill-typed ``ite`` of a
    real's ``between`` effect with integer bounds, and Spacer's level -1 cover recorded as
    the invariant when no state is initial). A cause found later and not yet fixed is named
    here, so the CI slice tolerates it only while it is open.
    """
    del spec, d
    return None
