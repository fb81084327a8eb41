"""What every check builds on: a verdict from k-induction, a result, names in a trace."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from medvla_safety.analysis.prove.engine import Prover
from medvla_safety.analysis.prove.results import ProofPart, PropertyResult, Trace, Verdict
from medvla_safety.runtime.spec.compiled import Property


def result_of(prop: Property, verdict: Verdict, message: str, **kw: Any) -> PropertyResult:
    """A property's result; a refutation notes whether its trace exists over the rationals only."""
    trace = kw.get("trace")
    if verdict is Verdict.REFUTED and trace is not None:
        kw.setdefault("rational_only", trace.rational_only)
    return PropertyResult(prop.id, prop.kind, verdict, message, **kw)


def from_k(
    prop: Property,
    pv: Prover,
    q: Any,
    span: int,
    ok: str,
    bad: str,
    explain: Callable[[Trace], tuple[str, ...]] | None = None,
    negated: Any = None,
    part: str = "main",
    *,
    spacer: bool = True,
) -> PropertyResult:
    """The result of k-induction (or Spacer) on the query ``q`` over paths of ``span`` steps."""
    verdict, k, trace, core, reason = pv.k_induction(q, span, explain, negated, spacer=spacer)
    if verdict is Verdict.PROVED and pv.last_invariant is not None:
        text, core = pv.last_invariant
        hint = ProofPart(name=part, method="invariant", core=core, invariant=text)
        return result_of(
            prop, verdict, f"{ok} (inductive invariant found by Spacer)", core=core, parts=(hint,)
        )
    if verdict is Verdict.PROVED:
        hint = ProofPart(name=part, method="k-induction", k=k, core=core, simple_path=True)
        return result_of(prop, verdict, f"{ok} (k-induction, k={k})", k=k, core=core, parts=(hint,))
    if verdict is Verdict.REFUTED:
        assert trace is not None
        note = " (over the rationals only: no float state near it)" if trace.rational_only else ""
        return result_of(
            prop,
            verdict,
            f"{bad} after {len(trace.steps) - 1 - span} step(s){note}",
            trace=trace,
            k=k,
            rational_only=trace.rational_only,
        )
    return result_of(
        prop, verdict, f"undecided: {reason}", trace=trace, reason_unknown=reason, k=None, core=core
    )


def track_name(pv: Prover, lit: Any) -> str:
    """The name of the tracked assertion ``lit`` (as it appears in an unsat core)."""
    for n, t in pv.enc.tracks.items():
        if t.get_id() == lit.get_id():
            return n
    return str(lit)


def gate_view(pv: Prover, state: Mapping[str, object]) -> dict[str, object]:
    """A trace state as the gate sees it: no hidden variables, rationals as floats."""
    from fractions import Fraction

    out: dict[str, object] = {}
    for n, v in pv.spec.variables.items():
        if v.kind == "hidden":
            continue
        val = state[n]
        out[n] = float(val) if isinstance(val, Fraction) else val
    return out
