"""Recovery: from every reachable state a bounded run reaches safety, by quantifier elimination."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove.engine import Prover
from medvla_safety.analysis.prove.outcomes import gate_view, result_of, track_name
from medvla_safety.analysis.prove.results import (
    ProofPart,
    PropertyResult,
    Trace,
    TraceStep,
    Verdict,
)
from medvla_safety.analysis.prove.solver import make_solver
from medvla_safety.runtime.expr import z3_terms
from medvla_safety.runtime.spec.compiled import Property


def _recovery_runs(pv: Prover, prop: Property, tag: str) -> tuple[Any, list[Any]]:
    """``exists run: R(s_j)`` for runs of j <= k steps of the function from state ``tag``0.

    Returns the body (a disjunction over j, over the states ``tag``1… and intermediate
    states ``tag``m0…) and the terms bound by the quantifier.
    """
    assert prop.function is not None and prop.restores is not None and prop.within is not None
    enc = pv.enc
    action = pv.spec.functions[prop.function]
    goal, k = prop.restores, prop.within
    bound: list[Any] = []
    steps: list[Any] = []
    options = [enc.term(goal, enc.vars(f"{tag}0"))]
    for i in range(k):
        pre, mid, post = enc.vars(f"{tag}{i}"), enc.vars(f"{tag}m{i}"), enc.vars(f"{tag}{i + 1}")
        free, body = enc.successor(action, pre, mid, post)
        bound += [*free, *post.values()]
        steps += [enc.guard(action, pre), body]
        options.append(z3.And(*steps, enc.term(goal, post)))
    return z3.Or(*options), bound


def eliminate(
    enc: Any,
    formula: Any,
    timeout_ms: int,
    order: tuple[str, ...] = ("qe2", "qe", "qe_rec"),
) -> Any:
    """``formula`` with its quantifiers eliminated, or ``formula`` itself.

    Z3's ``qe2``, ``qe`` and ``qe_rec`` are tried in ``order``; each is fast on some formulas
    and stalls on others, so each is tried briefly (250 ms), then with a third of
    ``timeout_ms``. No tactic's answer is trusted: a quantifier-free result is used only
    when the solver shows it equivalent to ``formula`` (:func:`_equivalent`); ``qe2`` and
    ``qe_rec`` of Z3 5.4 turn ``exists p: p == m and p <= 1`` into ``true``, which this
    rejects. When no result is verified the quantified formula is returned: a solver given
    it may answer unknown, which is reported as UNKNOWN, never as a verdict.
    """
    for budget in sorted({min(250, timeout_ms), max(1, timeout_ms // 3)}):
        for tactic in order:
            try:
                pipeline = z3.Then(z3.Tactic("simplify", enc.ctx), z3.Tactic(tactic, enc.ctx))
                goal = z3.TryFor(pipeline, budget)(formula)
            except z3.Z3Exception:
                continue
            # the subgoals are alternatives: their disjunction, each the conjunction of its own
            result = enc.disj(enc.conj(f for f in g) for g in goal)
            # checking may take longer than eliminating: a first-pass result that is right
            # gets a second's check instead of being eliminated again with a longer budget
            if _equivalent(enc, formula, result, max(budget, min(1000, timeout_ms // 3))):
                return result
    return formula


def _equivalent(enc: Any, formula: Any, result: Any, timeout_ms: int) -> bool:
    """The solver shows ``formula`` and the quantifier-free ``result`` equivalent.

    Two queries, each unsat when the direction holds: ``formula and not result`` (quantifier
    free for an outer ``exists``: its variables become fresh constants) and ``result and not
    formula`` (a universally quantified one: the direction a PROVED verdict needs, that
    ``result`` implies the quantified formula). Anything but two unsat answers, a timeout
    included, rejects ``result``.
    """
    for query in (z3.And(formula, z3.Not(result)), z3.And(result, z3.Not(formula))):
        solver = z3.Solver(ctx=enc.ctx)
        solver.set("timeout", max(1, timeout_ms))
        solver.add(query)
        if solver.check() != z3.unsat:
            return False
    return True


def check_recovery(pv: Prover, prop: Property) -> PropertyResult:
    """From every state satisfying ``when``, the function can restore ``restores`` in k steps.

    ``exists s0: facts(s0), lemmas(s0), when(s0), not (exists run of <= k steps of the
    function from s0 ending in restores)`` is unsatisfiable: PROVED. Z3 gets the quantified
    query first (briefly: it is usually quick); when that is undecided the inner quantifier
    is eliminated (linear real arithmetic admits it) and the query asked again. A model is a
    degraded state from which the function can never restore readiness in time: REFUTED,
    with a trace of one such attempt.
    """
    assert prop.condition is not None and prop.function is not None
    enc = pv.enc
    s0 = enc.vars("rc0")
    body, bound = _recovery_runs(pv, prop, "rc")
    solver = _recovery_solver(pv, s0)
    scopes = solver.num_scopes()
    solver.push()  # this property's scopes: all popped, whatever the answer
    try:
        return _recovery_verdict(pv, prop, solver, s0, body, bound)
    finally:
        solver.pop(solver.num_scopes() - scopes)


def _recovery_solver(pv: Prover, s0: dict[str, Any]) -> Any:
    """The solver every recovery check of ``pv`` shares: facts and lemmas of ``s0``.

    Lemmas only grow during a proof run; those proved since the last recovery check are
    added first, so each check sees exactly the facts and the lemmas proved so far.
    """
    enc = pv.enc
    if pv.recovery_solver is None:
        solver = make_solver(pv.options, enc.ctx)
        enc.assert_named(solver, enc.state_facts(s0))
        pv.recovery_solver = (solver, 0)
    solver, known = pv.recovery_solver
    for name, expr in pv.ind.lemmas[known:]:
        enc.assert_named(solver, [(f"lemma:{name}", enc.term(expr, s0))])
    pv.recovery_solver = (solver, len(pv.ind.lemmas))
    return solver


def _recovery_verdict(
    pv: Prover, prop: Property, solver: Any, s0: dict[str, Any], body: Any, bound: list[Any]
) -> PropertyResult:
    """The recovery query of ``prop`` in ``solver`` (facts and lemmas already asserted)."""
    assert prop.condition is not None and prop.function is not None
    enc, k = pv.enc, prop.within or 1
    when = enc.term(prop.condition, s0)
    solver.add(when)
    if z3_terms.check(solver, list(enc.tracks.values())) == z3.unsat:
        return result_of(
            prop,
            Verdict.REFUTED,
            f"vacuous: no state satisfies 'when' ({prop.texts.get('when', '')})",
        )
    can = z3.Exists(bound, body)
    solver.push()
    solver.set("timeout", min(pv.options.timeout_ms, 200))
    solver.add(z3.Not(can))
    res = z3_terms.check(solver, list(enc.tracks.values()))
    solver.set("timeout", pv.options.timeout_ms)
    if res != z3.sat and res != z3.unsat:
        solver.pop()
        solver.add(z3.Not(eliminate(enc, can, pv.options.timeout_ms)))
        res = z3_terms.check(solver, list(enc.tracks.values()))
    what = f"{prop.function} restores '{prop.texts.get('restores', '')}'"
    if res == z3.unsat:
        core = tuple(sorted(track_name(pv, c) for c in solver.unsat_core()))
        return result_of(
            prop,
            Verdict.PROVED,
            f"from every state where '{prop.texts.get('when', '')}', {what} within {k} step(s)",
            core=core,
            depth=k,
            parts=(ProofPart(name="main", method="recovery", depth=k, core=core),),
        )
    if res != z3.sat:
        why = solver.reason_unknown()
        return result_of(prop, Verdict.UNKNOWN, f"undecided: {why}", reason_unknown=why)
    state = enc.state_values(solver.model(), "rc0")
    return result_of(
        prop,
        Verdict.REFUTED,
        f"from a state where '{prop.texts.get('when', '')}', no run of at most {k} "
        f"{prop.function} step(s) restores readiness",
        trace=_recovery_attempt(pv, prop, state),
    )


def _recovery_attempt(pv: Prover, prop: Property, state: Mapping[str, object]) -> Trace:
    """The degraded state, and (when the function is enabled) one run of it that fails."""
    from medvla_safety.runtime.expr.to_z3 import literal

    assert prop.function is not None and prop.restores is not None
    enc, spec, k = pv.enc, pv.spec, prop.within or 1
    hidden = tuple(n for n, v in spec.variables.items() if v.kind == "hidden")
    s0 = enc.vars("ra0")
    fix = [s0[n] == literal(state[n], v.type, enc.enums) for n, v in spec.variables.items()]
    action = spec.functions[prop.function]
    label = enc.label_of[action.label]
    steps = [TraceStep(0, state, None)]
    solver = make_solver(pv.options, enc.ctx)
    solver.add(*fix)
    for i in range(k):
        pre, mid, post = enc.vars(f"ra{i}"), enc.vars(f"ram{i}"), enc.vars(f"ra{i + 1}")
        solver.add(enc.guard(action, pre))
        solver.add(*[c for _, c in enc.effects(pre, label, mid)])
        solver.add(*[c for _, c in enc.environment(mid, post)])
        solver.add(*[c for _, c in enc.state_facts(post)])
        if solver.check() != z3.sat:
            break
        model = solver.model()
        steps = [
            TraceStep(j, enc.state_values(model, f"ra{j}"), prop.function if j <= i else None)
            for j in range(i + 2)
        ]
    ran = len(steps) - 1
    lines = [
        f"s0 satisfies 'when' ({prop.texts.get('when', '')}); every run of at most {k} "
        f"{prop.function} step(s) from it ends where "
        f"'{prop.texts.get('restores', '')}' fails",
    ]
    if ran == 0:
        lines.append(
            f"{prop.function} is not enabled in s0"
            if not pv.spec.compiled_guards[prop.function](gate_view(pv, state))
            else f"{prop.function} has no next state the environment allows from s0"
        )
    else:
        lines.append(f"one such run: {' → '.join([prop.function] * ran)} (s0 … s{ran})")
    return Trace("counterexample", tuple(steps), False, tuple(lines), hidden)
