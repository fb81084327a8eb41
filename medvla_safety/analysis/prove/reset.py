"""The built-in check ``wf:reset-keeps-invariants``: the state after an operator reset.

``Gate.reset`` applies the spec's reset action (``task.reset``; none: no effect) to the gate's
controlled variables, in the state the gate last judged, and does not judge the next state
against a transition rule (the world moved while the operator worked): the first state after
a reset is any state with those controlled values that satisfies the domains and the
assumptions. Every proved state property (the lemmas: invariants, action and
``always_enabled`` properties, latches) must hold there too, or the gate would accept a state
outside the proved system. The state the reset starts from is any state satisfying the
domains, the assumptions and the lemmas (every reachable one does), whatever the reset
action's guard says: the gate applies the action's effects without judging its guard.
"""

from __future__ import annotations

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
from medvla_safety.runtime.expr.text import to_text

__all__ = ["RESET_CHECK", "wf_reset"]

RESET_CHECK = "wf:reset-keeps-invariants"
"""The id of the check in proof reports and certificates."""


def _wf(verdict: Verdict, message: str, **kw: Any) -> PropertyResult:
    return PropertyResult(RESET_CHECK, "well-formed", verdict, message, **kw)


def wf_reset(pv: Prover) -> PropertyResult:
    """Every lemma proved so far holds in every state a reset can leave the gate's run in.

    Returns:
        PROVED (core: the lemmas and assumptions used), REFUTED with a two-state
        counterexample (the state reset from, the state after) naming the property that
        fails, or UNKNOWN.
    """
    enc, spec = pv.enc, pv.spec
    reset = spec.task.reset
    action = None if reset is None else spec.operator[reset]
    label = "gate reset (no operator action)" if action is None else action.label
    lemmas = list(pv.ind.lemmas)
    if not lemmas:
        return _wf(
            Verdict.PROVED,
            "no proved state property to keep after a reset",
            parts=(ProofPart(name="main", method="reset"),),
        )
    solver = make_solver(pv.options, enc.ctx)
    pre, mid, post = enc.vars("rp"), enc.vars("rm"), enc.vars("rq")
    enc.assert_named(solver, enc.state_facts(pre))
    for name, expr in lemmas:
        enc.assert_named(solver, [(f"lemma:{name}", enc.term(expr, pre))])
    if action is not None:
        act = enc.label("rp")
        z3_terms.add(solver, act == enc.label_of[action.label])
        enc.assert_named(solver, enc.effects(pre, act, mid))
        after = mid
    else:
        after = pre
    for n, v in spec.variables.items():
        if v.kind == "controlled":
            z3_terms.add(solver, post[n] == after[n])
    enc.assert_named(solver, enc.state_facts(post))
    hidden = tuple(n for n, v in spec.variables.items() if v.kind == "hidden")
    core: set[str] = set()
    undecided: list[str] = []
    for name, expr in lemmas:
        solver.push()
        try:
            solver.add(z3.Not(enc.term(expr, post)))
            tracks = dict(enc.tracks)
            res = z3_terms.check(solver, list(tracks.values()))
            if res == z3.sat:
                model = solver.model()
                before = enc.state_values(model, "rp")
                state = enc.state_values(model, "rq")
                lines = (
                    f"{label} from s0 leaves the gate's run in s1 (controlled variables by its "
                    "effects, observed and hidden ones as the operator left them, no transition "
                    f"rule judged), where the proved property {name!r} fails: {to_text(expr)}",
                )
                trace = Trace(
                    "counterexample",
                    (TraceStep(0, before, label), TraceStep(1, state)),
                    False,
                    lines,
                    hidden,
                )
                return _wf(
                    Verdict.REFUTED,
                    f"after a reset ({label}) the gate can accept a state that violates the "
                    f"proved property {name!r}",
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
        f"every proved state property holds in every state a reset ({label}) can leave the "
        "gate's run in",
        core=names,
        parts=(ProofPart(name="main", method="reset", core=names),),
    )
