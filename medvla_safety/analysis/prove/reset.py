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

Such a state need not be reachable without resets (the operator may leave the observed
variables anywhere the domains and assumptions allow), and the k-induction proofs speak only
of reachable states. So the check also requires the proved properties to be inductive
together (every step of the model from a state where they hold keeps them, and keeps every
proved latch and ``step`` relation: ``world_moved.steps_keep_them``); then every state of a
run with resets is covered. Where they are not, the check is UNKNOWN with the counterexample
to induction (add the invariant that makes them inductive). Where a reset cannot change the
state at all (every variable is controlled and the reset applies no effect that changes one),
the run stays in the reachable state it was in and no induction is needed.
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
from medvla_safety.analysis.prove.world_moved import safety_obligations, steps_keep_them
from medvla_safety.runtime.expr import z3_terms
from medvla_safety.runtime.expr.text import to_text

__all__ = ["RESET_CHECK", "wf_reset"]

RESET_CHECK = "wf:reset-keeps-invariants"
"""The id of the check in proof reports and certificates."""


def _wf(verdict: Verdict, message: str, **kw: Any) -> PropertyResult:
    return PropertyResult(RESET_CHECK, "well-formed", verdict, message, **kw)


def wf_reset(pv: Prover) -> PropertyResult:
    """Every lemma proved so far holds in every state a reset can leave the gate's run in.

    Run after every property (it uses what they proved).

    Returns:
        PROVED (core: the lemmas and assumptions used), REFUTED with a two-state
        counterexample (the state reset from, the state after) naming the property that
        fails, or UNKNOWN: undecided, or the proved properties are not inductive together
        (with the counterexample to induction).
    """
    obligations = safety_obligations(pv)
    if not obligations:
        return _wf(
            Verdict.PROVED,
            "no proved safety property to keep after a reset",
            parts=(ProofPart(name="main", method="reset"),),
        )
    found = _after_reset(pv)
    if isinstance(found, PropertyResult):
        return found
    core, undecided, changes = found
    label = _label(pv)
    if not changes and not undecided:  # the run stays in the reachable state it was in
        names = tuple(sorted(core))
        return _wf(
            Verdict.PROVED,
            f"a reset ({label}) leaves the state as it is (every variable is the gate's and "
            "no effect changes it), so the run stays in a state the proofs cover",
            core=names,
            parts=(ProofPart(name="main", method="reset-keeps-state", core=names),),
        )
    failed, stepped = steps_keep_them(pv, obligations, _wf, "a state a reset leaves the run in")
    if failed is not None:
        return failed
    undecided += stepped.undecided
    if undecided:
        return _wf(Verdict.UNKNOWN, "undecided", reason_unknown="; ".join(undecided))
    names = tuple(sorted(core | stepped.core))
    return _wf(
        Verdict.PROVED,
        f"every proved state property holds in every state a reset ({label}) can leave the "
        "gate's run in, and the proved properties are inductive, so they cover every state "
        "after it",
        core=names,
        parts=(ProofPart(name="main", method="reset", core=names),),
    )


def _label(pv: Prover) -> str:
    reset = pv.spec.task.reset
    return "gate reset (no operator action)" if reset is None else pv.spec.operator[reset].label


def _after_reset(pv: Prover) -> PropertyResult | tuple[set[str], list[str], bool]:
    """The REFUTED result for a lemma a reset can break, else what the reset keeps.

    That is (the core, the undecided parts, whether a reset can change the state at all:
    True when undecided).
    """
    enc, spec = pv.enc, pv.spec
    reset = spec.task.reset
    action = None if reset is None else spec.operator[reset]
    label = _label(pv)
    lemmas = list(pv.ind.lemmas)
    core: set[str] = set()
    undecided: list[str] = []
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
    solver.push()
    try:  # can the state after a reset differ from the state it was reset from?
        solver.add(enc.disj(pre[n] != post[n] for n in spec.variables))
        tracks = dict(enc.tracks)
        changes = z3_terms.check(solver, list(tracks.values())) != z3.unsat
        if not changes:
            by_id = {lit.get_id(): n for n, lit in tracks.items()}
            core |= {by_id[c.get_id()] for c in solver.unsat_core() if c.get_id() in by_id}
    finally:
        solver.pop()
    return core, undecided, changes
