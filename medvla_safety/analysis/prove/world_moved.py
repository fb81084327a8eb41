"""The built-in check ``wf:world-moved-keeps-invariants``: a step in which nothing executes.

``Gate.check(fresh, proposal, shown=...)`` rejects ``state/world-moved`` when the function's
guard held in the state the proposer was shown and fails in the fresh one: nothing executes,
no halt protocol runs, and ``Loop`` asks again. A rejection while the gate is latched executes
nothing either. The gate's run records such a step as the environment moving alone: the next
state it judges keeps the controlled variables and follows the transition rules from the
state judged (``mid`` is that state as it is), which the model's steps never do (each takes
an action whose effects give ``mid``). So this check proves that the proved system is closed
under such a step: from any state satisfying the domains, the assumptions and every proved
state property (the lemmas), a step with no action (controlled variables unchanged, the
environment moving by its rules, the next state within the domains and assumptions) ends
in a state where every lemma holds again, and where every proved ``step`` property without
a ``function`` and every proved latch's "no step clears the flag" holds across the step.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove.engine import Prover
from medvla_safety.analysis.prove.results import (
    ProofPart,
    PropertyResult,
    Trace,
    TraceStep,
    Verdict,
)
from medvla_safety.analysis.prove.solver import make_solver
from medvla_safety.runtime.expr import z3_terms
from medvla_safety.runtime.expr.nodes import Expr
from medvla_safety.runtime.expr.text import to_text

__all__ = ["NOTHING_EXECUTED", "WORLD_MOVED_CHECK", "wf_world_moved"]

WORLD_MOVED_CHECK = "wf:world-moved-keeps-invariants"
"""The id of the check in proof reports and certificates."""

NOTHING_EXECUTED = "world moved (nothing executed)"
"""The label of the step in a counterexample: a rejection that executed nothing."""

_Relation = Callable[[dict[str, Any], dict[str, Any]], Any]


def _wf(verdict: Verdict, message: str, **kw: Any) -> PropertyResult:
    return PropertyResult(WORLD_MOVED_CHECK, "well-formed", verdict, message, **kw)


def _obligations(pv: Prover) -> list[tuple[str, str, _Relation]]:
    """(property id, its text, its relation over (pre, post)) for every proved property."""
    enc, spec = pv.enc, pv.spec

    def after(expr: Expr, pre: dict[str, Any], post: dict[str, Any]) -> Any:
        return enc.term(expr, post)

    def across(expr: Expr, pre: dict[str, Any], post: dict[str, Any]) -> Any:
        return enc.term(expr, pre, post)

    def kept(flag: str, pre: dict[str, Any], post: dict[str, Any]) -> Any:
        return z3.Implies(pre[flag], post[flag])

    out: list[tuple[str, str, _Relation]] = [
        (name, to_text(expr), functools.partial(after, expr)) for name, expr in pv.ind.lemmas
    ]
    for prop in spec.properties:
        if prop.id not in pv.proved:
            continue
        if prop.kind == "latch" and prop.flag is not None:
            flag = prop.flag
            text = f"{flag} implies next({flag})"
            out.append((f"{prop.id} (no step clears {flag})", text, functools.partial(kept, flag)))
        elif prop.kind == "step" and prop.function is None and prop.condition is not None:
            rel = prop.condition
            out.append((prop.id, to_text(rel), functools.partial(across, rel)))
    return out


def wf_world_moved(pv: Prover) -> PropertyResult:
    """Every proved safety property survives a step in which no function executes.

    Run after every property (it uses what they proved). Liveness (``terminates``,
    ``reachable``, ``live``, ``recovery``) is not at stake: a re-ask is bounded by the loop's
    cycle budget, not by the spec's measure.

    Returns:
        PROVED (core: the lemmas, environment rules and assumptions used), REFUTED with a
        two-state counterexample (the state judged, the next state after nothing executed)
        naming the property that fails, or UNKNOWN (never PROVED when undecided).
    """
    enc, spec = pv.enc, pv.spec
    obligations = _obligations(pv)
    if not obligations:
        return _wf(
            Verdict.PROVED,
            "no proved safety property to keep when nothing executes",
            parts=(ProofPart("main", "world-moved"),),
        )
    solver = make_solver(pv.options, enc.ctx)
    pre, post = enc.vars("wp"), enc.vars("wq")
    enc.assert_named(solver, enc.state_facts(pre))
    for name, expr in pv.ind.lemmas:
        enc.assert_named(solver, [(f"lemma:{name}", enc.term(expr, pre))])
    # nothing executed: the environment moves from the state as it is (mid = pre)
    enc.assert_named(solver, enc.environment(pre, post))
    enc.assert_named(solver, enc.state_facts(post))
    hidden = tuple(n for n, v in spec.variables.items() if v.kind == "hidden")
    core: set[str] = set()
    undecided: list[str] = []
    for name, text, relation in obligations:
        solver.push()
        try:
            solver.add(z3.Not(relation(pre, post)))
            tracks = dict(enc.tracks)
            res = z3_terms.check(solver, list(tracks.values()))
            if res == z3.sat:
                model = solver.model()
                before = enc.state_values(model, "wp")
                after = enc.state_values(model, "wq")
                lines = (
                    "a rejection that executes nothing in s0 (state/world-moved, or any "
                    "rejection while latched) leaves the controlled variables as they are "
                    "and lets the environment move by its rules to s1, where the proved "
                    f"property {name!r} fails: {text}",
                )
                trace = Trace(
                    "counterexample",
                    (TraceStep(0, before, NOTHING_EXECUTED), TraceStep(1, after)),
                    False,
                    lines,
                    hidden,
                )
                return _wf(
                    Verdict.REFUTED,
                    "when nothing executes (a world-moved re-ask) the environment can take the "
                    f"gate's run to a state that violates the proved property {name!r}",
                    trace=trace,
                )
            if res == z3.unsat:
                by_id = {lit.get_id(): n for n, lit in tracks.items()}
                core |= {by_id[c.get_id()] for c in solver.unsat_core() if c.get_id() in by_id}
            else:
                undecided.append(f"{name}: {solver.reason_unknown()}")
        finally:
            solver.pop()
    if undecided:
        return _wf(Verdict.UNKNOWN, "undecided", reason_unknown="; ".join(undecided))
    names = tuple(sorted(core))
    return _wf(
        Verdict.PROVED,
        "every proved safety property holds after a step in which nothing executes (a "
        "world-moved re-ask: controlled variables kept, the environment moving by its rules)",
        core=names,
        parts=(ProofPart("main", "world-moved", core=names),),
    )
