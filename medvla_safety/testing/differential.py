"""Differential testing: the prover, the cvc5 re-check and the explicit-state oracle agree.

:func:`compare` runs all three on one spec and returns every disagreement:

- ``false-proved``: the prover says PROVED and the oracle found a real violating path;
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

from medvla_safety.oracle import (
    Confirmation,
    OracleReport,
    OracleStep,
    Outcome,
    check_spec,
    confirm_trace,
)
from medvla_safety.spec.compiled import Spec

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
    from medvla_safety.prove import Verdict, prove
    from medvla_safety.prove.solver import SolverOptions

    report = prove(spec, SolverOptions(timeout_ms=timeout_ms))
    oracle = check_spec(spec)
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
        from medvla_safety.certify import certify
        from medvla_safety.prove.certificate import Certificate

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
    """The open issue item that explains ``d``, or None for a new disagreement.

    - issue 21 item 1: k-induction's simple-path constraint hides a violation whose step
      leaves the state unchanged (a stutter) or returns to an earlier state: a false PROVED
      of a step or terminates property whose oracle path ends in a step to a state already
      on it.
    - issue 21 item 8: ``wf:steps-complete`` PROVED although a step is blocked (Z3's qe2
      answer trusted).
    - found by this campaign: ``certify`` writes ``(ite (>= 0 0.0) 0 0.0)`` (an Int and a
      Real branch) for a ``between`` effect with integer bounds on a real variable, and cvc5
      rejects the script (``tests/prove/regressions/between-integer-bounds-on-a-real.yaml``).
    - found by this campaign: when no state is initial, a PROVED verdict found by Spacer
      records ``true`` as its invariant (``fp.get_cover_delta(-1, Inv)``), which does not
      imply the property: cvc5 answers sat on its ``property`` obligation
      (``tests/prove/regressions/no-initial-state-spacer-invariant.yaml``).
    """
    if d.property_id == "wf:steps-complete" and d.kind in ("false-proved", "certify-rejects"):
        return "issue 21 item 8 (wf:steps-complete PROVED on a blocked step)"
    ill_typed = any("Branches of the ITE" in c for c in d.certify)
    if d.property_id == "wf:effects-in-domain" and d.kind == "certify-rejects" and ill_typed:
        return (
            "differential campaign (issue 21 part 2): certify writes an ill-typed ite "
            "for a between effect on a real with integer bounds"
        )
    if d.property_id.startswith("wf:") and d.kind != "certify-rejects":
        return None
    invariant_only = bool(d.certify) and all(
        c.split(": ")[0].endswith("/property") for c in d.certify
    )
    no_init = check_spec(spec).result("wf:init-satisfiable").outcome is Outcome.VIOLATED
    if d.kind == "certify-rejects" and invariant_only and no_init:
        return (
            "differential campaign (issue 21 part 2): with no initial state, the prover "
            "records Spacer's level -1 cover (true) as the invariant"
        )
    if d.property_id.startswith("wf:"):
        return None
    path = d.path
    # the violating step returns to a state already on the path (a stutter, at its simplest):
    # the induction step's "all states distinct" excluded exactly such steps
    revisit = len(path) >= 2 and any(step.state == path[-1].state for step in path[:-1])
    if d.kind in ("false-proved", "certify-rejects") and revisit:
        return "issue 21 item 1 (k-induction misses a stuttering violation)"
    return None
