"""One check per property kind, and the built-in well-formedness checks (``wf:``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.expr import z3_terms
from medvla_safety.expr.nodes import Expr, Kind
from medvla_safety.expr.text import to_text
from medvla_safety.prove.engine import Prover, _Path
from medvla_safety.prove.results import ProofPart, PropertyResult, Trace, TraceStep, Verdict
from medvla_safety.prove.solver import make_solver
from medvla_safety.spec.compiled import Property, Spec

__all__ = ["check_property", "eliminate", "lemma_of", "well_formedness"]


def _result(prop: Property, verdict: Verdict, message: str, **kw: Any) -> PropertyResult:
    trace = kw.get("trace")
    if verdict is Verdict.REFUTED and trace is not None:
        kw.setdefault("rational_only", trace.rational_only)
    return PropertyResult(prop.id, prop.kind, verdict, message, **kw)


def _from_k(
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
    verdict, k, trace, core, reason = pv.k_induction(q, span, explain, negated, spacer=spacer)
    if verdict is Verdict.PROVED and pv.last_invariant is not None:
        text, core = pv.last_invariant
        hint = ProofPart(part, "invariant", core=core, invariant=text)
        return _result(
            prop, verdict, f"{ok} (inductive invariant found by Spacer)", core=core, parts=(hint,)
        )
    if verdict is Verdict.PROVED:
        hint = ProofPart(part, "k-induction", k=k, core=core, simple_path=True)
        return _result(prop, verdict, f"{ok} (k-induction, k={k})", k=k, core=core, parts=(hint,))
    if verdict is Verdict.REFUTED:
        assert trace is not None
        note = " (over the rationals only: no float state near it)" if trace.rational_only else ""
        return _result(
            prop,
            verdict,
            f"{bad} after {len(trace.steps) - 1 - span} step(s){note}",
            trace=trace,
            k=k,
            rational_only=trace.rational_only,
        )
    return _result(
        prop, verdict, f"undecided: {reason}", trace=trace, reason_unknown=reason, k=None, core=core
    )


def lemma_of(spec: Spec, prop: Property) -> Expr | None:
    """The state invariant a PROVED property contributes as a lemma (None: not a state one)."""
    from medvla_safety.expr.nodes import BOOL, And, Implies, Not, Var

    if prop.kind == "invariant":
        return prop.condition
    if prop.kind == "always_enabled" and prop.function is not None:
        return spec.functions[prop.function].guard
    if prop.kind == "action" and prop.function is not None and prop.condition is not None:
        return Implies(spec.functions[prop.function].guard, prop.condition, type=BOOL)
    if prop.kind == "latch" and prop.flag is not None:
        flag = Var(prop.flag, type=BOOL)
        others = [a for n, a in spec.functions.items() if n not in prop.allowed]
        blocked = tuple(Not(a.guard, type=BOOL) for a in others) or (flag,)
        return Implies(flag, And(blocked, type=BOOL), type=BOOL)
    return None


def check_invariant(pv: Prover, prop: Property) -> PropertyResult:
    assert prop.condition is not None
    cond = prop.condition
    r = _from_k(
        prop,
        pv,
        pv.state_q(cond),
        0,
        "holds in every reachable state",
        "violated in a reachable state",
        pv.explain_state(cond, "state s{i} violates: " + to_text(cond)),
    )
    if r.verdict is Verdict.PROVED:
        pv.lemma(prop.id, cond)
    return r


def check_action(pv: Prover, prop: Property) -> PropertyResult:
    assert prop.condition is not None and prop.function is not None
    action = pv.spec.functions[prop.function]
    cond = prop.condition

    def q(p: _Path, i: int) -> Any:
        s = p.state(i)
        return z3.Implies(pv.enc.guard(action, s), pv.enc.term(cond, s))

    def at_decision(trace: Trace) -> tuple[str, ...]:
        head = (
            f"{prop.function} is enabled in state s{trace.steps[-1].index}, "
            f"but its required condition fails:"
        )
        return (head, *pv.explain_state(cond, "{i}")(trace)[1:])

    explain: Callable[[Trace], tuple[str, ...]] = at_decision

    def at_instant(p: _Path, i: int) -> Any:
        s = p.state(i)
        return z3.And(pv.tracked_guard(action, s), z3.Not(pv.enc.term(cond, s)))

    negated = at_instant
    ok = f"{prop.function} is enabled only when the condition holds"
    bad = f"{prop.function} enabled where the condition fails"
    spacer = True
    if prop.during_execution:
        # The violation: the guard holds in a reachable state and the condition fails at some
        # instant of the execution window. The induction hypotheses (q at earlier states)
        # stay the decision-instant condition, which the property implies: assuming less is
        # sound. Spacer would prove the hypothesis form only, so it is not used here.
        spacer = False
        ok = f"{prop.function} is enabled only when the condition holds for its whole execution"
        bad = f"{prop.function} enabled where the condition fails during its execution"
        explain = _execution_explainer(pv, prop)

        def during(p: _Path, i: int) -> Any:
            s = p.state(i)
            x, window = pv.enc.execution(action.name, s, f"{p.prefix}{i}")
            tracked = [c if n is None else z3.Implies(pv.enc.track(n), c) for n, c in window]
            return z3.And(pv.tracked_guard(action, s), *tracked, z3.Not(pv.enc.term(cond, x)))

        negated = during

    r = _from_k(prop, pv, q, 0, ok, bad, explain, negated, spacer=spacer)
    if prop.during_execution and r.verdict is Verdict.REFUTED and r.k is not None:
        # a violation at the decision instant itself is the plainer counterexample (and one a
        # plant without drift replays): show it when one exists at the same depth
        n = r.k + 1
        found = pv.base.check(n, [at_instant(pv.base, r.k)])
        if found.result == z3.sat:
            trace = pv._counterexample(found, n, at_decision)
            r = dataclasses.replace(
                r,
                trace=trace,
                rational_only=trace.rational_only,
                message=f"{r.message}; the condition fails already at the decision instant",
            )
        else:
            r = dataclasses.replace(
                r,
                message=f"{r.message}; only through drift during the execution (a replay on "
                "a plant that does not drift cannot show it)",
            )
    lemma = lemma_of(pv.spec, prop)
    if r.verdict is Verdict.PROVED and lemma is not None:
        pv.lemma(prop.id, lemma)
    if r.trace is not None and r.trace.from_init:
        # the violation is executing the function from the last state: show it as the action
        last = r.trace.steps[-1]
        steps = (*r.trace.steps[:-1], TraceStep(last.index, last.state, prop.function))
        r = dataclasses.replace(r, trace=dataclasses.replace(r.trace, steps=steps))
    return r


def _execution_explainer(pv: Prover, prop: Property) -> Callable[[Trace], tuple[str, ...]]:
    """Why the condition fails during the execution from a counterexample's last state.

    The trace holds the decision state; a small exact query finds the instant of the window
    (age, skew, time into the execution) and the drifted values at which the condition fails.
    """
    from medvla_safety.expr.text import show_value
    from medvla_safety.expr.to_z3 import literal

    enc, spec = pv.enc, pv.spec
    timing = spec.timing
    assert timing is not None and prop.function is not None and prop.condition is not None
    fn, cond = prop.function, prop.condition
    window = timing.window_s(fn)

    def run(trace: Trace) -> tuple[str, ...]:
        last = trace.steps[-1]
        state = {n: literal(last.state[n], v.type, enc.enums) for n, v in spec.variables.items()}
        x, parts = enc.execution(fn, state, "explain")
        solver = make_solver(pv.options, enc.ctx)
        solver.add(*[c for _, c in parts], z3.Not(enc.term(cond, x)))
        lines = [
            f"{fn} is enabled in state s{last.index}, but its required condition fails during "
            f"its execution: up to {show_value(window)} s after the state's measurement (age "
            f"<= {show_value(timing.max_state_age_s)} s + clock skew <= "
            f"{show_value(timing.max_clock_skew_s)} s + {fn} <= "
            f"{show_value(timing.duration_s[fn])} s)"
        ]
        if solver.check() != z3.sat:
            return (*lines, "  (no drifted state found to show)")
        model = solver.model()
        moved = dict(last.state)
        for name, rate in timing.drift_per_s.items():
            value = enc.value(model, x[name], spec.variables[name])
            moved[name] = value
            if value != last.state[name]:
                lines.append(
                    f"  {name} may drift by up to {show_value(rate)} per s x "
                    f"{show_value(window)} s = {show_value(rate * window)}: from "
                    f"{show_value(last.state[name])} to "
                    f"{show_value(value)}"
                )
        at = dataclasses.replace(last, state=moved)
        fails = pv.explain_state(cond, "{i}")(dataclasses.replace(trace, steps=(at,)))[1:]
        return (*lines, *fails)

    return run


def check_always_enabled(pv: Prover, prop: Property) -> PropertyResult:
    assert prop.function is not None
    action = pv.spec.functions[prop.function]
    r = _from_k(
        prop,
        pv,
        lambda p, i: pv.enc.guard(action, p.state(i)),
        0,
        f"{prop.function} is enabled in every reachable state",
        f"{prop.function} disabled in a reachable state",
        pv.explain_state(action.guard, f"{prop.function}'s guard fails in s{{i}}:"),
    )
    if r.verdict is Verdict.PROVED:
        pv.lemma(prop.id, action.guard)
    return r


def check_latch(pv: Prover, prop: Property) -> PropertyResult:
    assert prop.flag is not None
    enc, spec, flag = pv.enc, pv.spec, prop.flag
    others = [a for n, a in spec.functions.items() if n not in prop.allowed]

    def blocked(p: _Path, i: int) -> Any:
        s = p.state(i)
        return z3.Implies(s[flag], enc.conj(z3.Not(enc.guard(a, s)) for a in others))

    def blocked_negated(p: _Path, i: int) -> Any:
        s = p.state(i)
        return z3.And(s[flag], enc.disj(pv.tracked_guard(a, s) for a in others))

    def holds(p: _Path, i: int) -> Any:
        pre, post, act = p.state(i), p.state(i + 1), p.action(i)
        clearers = [act == enc.label_of[f"operator:{c}"] for c in prop.cleared_by]
        return z3.Implies(z3.And(pre[flag], z3.Not(enc.disj(clearers))), post[flag])

    def explain_blocked(trace: Trace) -> tuple[str, ...]:
        s = trace.steps[-1].state
        enabled = [a.name for a in others if pv.spec.compiled_guards[a.name](_gate_view(pv, s))]
        return (
            f"{flag} is set in s{trace.steps[-1].index}, yet {', '.join(enabled) or '?'} "
            f"is enabled (only {', '.join(prop.allowed)} may be)",
        )

    def explain_holds(trace: Trace) -> tuple[str, ...]:
        last = trace.steps[-2]
        return (
            f"{flag} is set in s{last.index} and cleared in s{last.index + 1} by "
            f"{last.action}, which is not an operator reset",
        )

    parts = [
        _from_k(prop, pv, blocked, 0, "", "", explain_blocked, blocked_negated, "blocked"),
        _from_k(prop, pv, holds, 1, "", "", explain_holds, part="holds"),
    ]
    for r in parts:
        if r.verdict is Verdict.REFUTED:
            assert r.trace is not None
            what = (
                "another function is enabled while latched"
                if r is parts[0]
                else "the latch is cleared by something other than "
                + (", ".join(f"operator:{c}" for c in prop.cleared_by) or "nothing")
            )
            return _result(prop, Verdict.REFUTED, what, trace=r.trace, k=r.k)
    for r in parts:
        if r.verdict is Verdict.UNKNOWN:
            return r
    blocked_expr = lemma_of(spec, prop)
    assert blocked_expr is not None
    pv.lemma(prop.id, blocked_expr)
    core = tuple(sorted(set(parts[0].core) | set(parts[1].core)))
    ks = [r.k for r in parts if r.k is not None]
    return _result(
        prop,
        Verdict.PROVED,
        f"while {flag} is set only {', '.join(prop.allowed)} is enabled, and only "
        f"{', '.join('operator:' + c for c in prop.cleared_by) or 'nothing'} clears it",
        k=max(ks) if ks else None,
        core=core,
        parts=tuple(h for r in parts for h in r.parts),
    )


def check_live(pv: Prover, prop: Property) -> PropertyResult:
    enc, spec = pv.enc, pv.spec
    depth = prop.depth if prop.depth is not None else pv.options.bmc_depth
    witnesses: dict[str, Trace] = {}
    hints: list[ProofPart] = []
    problems: list[str] = []
    unknown: list[str] = []
    first_trace: Trace | None = None
    # one solver holds the domains and assumptions; each guard is asked in a scope of its own
    solver = make_solver(pv.options, pv.enc.ctx)
    s = enc.vars("live")
    enc.assert_named(solver, enc.state_facts(s))
    for name in prop.functions:
        action = spec.functions[name]
        # 1. the guard is satisfiable at all (under domains and assumptions)
        solver.push()
        clause_lits = {}
        for cname, c in enc.guard_clauses(action, s):
            lit = enc.boolean(f"clause|{cname}")
            clause_lits[str(lit)] = cname
            solver.add(z3.Implies(lit, c))
        lits = [enc.boolean(f"clause|{n}") for n in clause_lits.values()]
        res = z3_terms.check(solver, [*lits, *enc.tracks.values()])
        core = []
        if res == z3.unsat:
            core = sorted(clause_lits.get(str(c), _track_name(pv, c)) for c in solver.unsat_core())
        why_not = solver.reason_unknown() if res != z3.sat and res != z3.unsat else ""
        solver.pop()
        if res == z3.unsat:
            problems.append(f"{name}: contradictory guard ({', '.join(core)} cannot all hold)")
            continue
        if res != z3.sat:
            unknown.append(f"{name}: {why_not}")
            continue
        hints.append(ProofPart(f"satisfiable:{name}", "sat"))

        # 2. enabled in some reachable state
        def enabled(p: _Path, i: int, a: Any = action) -> Any:
            return enc.guard(a, p.state(i))

        verdict, trace, found, why = pv.find(enabled, depth)
        if trace is not None:
            witnesses[name] = trace
            hints.append(ProofPart(f"witness:{name}", "witness", depth=found))
            continue
        if verdict is Verdict.PROVED:
            problems.append(f"{name}: dead (never enabled in any reachable state; proved)")
        else:
            unknown.append(f"{name}: not enabled within depth {depth} ({why})")
    if problems:
        return _result(
            prop,
            Verdict.REFUTED,
            "; ".join(problems),
            witnesses=witnesses,
            depth=depth,
            trace=first_trace,
        )
    if unknown:
        return _result(
            prop,
            Verdict.UNKNOWN,
            "; ".join(unknown),
            witnesses=witnesses,
            depth=depth,
            reason_unknown="; ".join(unknown),
        )
    longest = max((len(t.steps) - 1 for t in witnesses.values()), default=0)
    return _result(
        prop,
        Verdict.PROVED,
        f"every function is enabled in some reachable state (witnesses within "
        f"{longest} step(s)); no guard is contradictory",
        witnesses=witnesses,
        depth=depth,
        parts=tuple(hints),
    )


def _track_name(pv: Prover, lit: Any) -> str:
    for n, t in pv.enc.tracks.items():
        if t.get_id() == lit.get_id():
            return n
    return str(lit)


def check_reachable(pv: Prover, prop: Property) -> PropertyResult:
    assert prop.condition is not None
    depth = prop.depth if prop.depth is not None else pv.options.bmc_depth
    verdict, trace, found, why = pv.find(pv.state_q(prop.condition), depth)
    if trace is not None:
        return _result(
            prop,
            Verdict.PROVED,
            f"reachable in {found} step(s): {' → '.join(trace.actions) or 'initially'}",
            trace=trace,
            depth=found,
            parts=(ProofPart("witness", "witness", depth=found),),
        )
    if verdict is Verdict.PROVED:
        return _result(
            prop,
            Verdict.REFUTED,
            "the goal is unreachable: its negation is an invariant (proved)",
            depth=depth,
        )
    return _result(
        prop,
        Verdict.UNKNOWN,
        f"no witness within depth {depth}; {why}",
        depth=depth,
        reason_unknown=why,
    )


def check_terminates(pv: Prover, prop: Property) -> PropertyResult:
    assert prop.condition is not None and prop.measure is not None
    enc, term_expr, meas = pv.enc, prop.condition, prop.measure
    operator_labels = [enc.label_of[a.label] for a in pv.spec.operator.values()]

    # The measure is at least 1 in every non-terminal state: with it at most N initially and
    # falling by at least 1 each decision, no non-terminal state is left after N decisions
    # (>= 0 would allow one with measure 0, a decision too late).
    def positive(p: _Path, i: int) -> Any:
        s = p.state(i)
        return z3.Implies(z3.Not(enc.term(term_expr, s)), enc.term(meas, s) >= 1)

    def decreases(p: _Path, i: int) -> Any:
        pre, post, act = p.state(i), p.state(i + 1), p.action(i)
        by_operator = enc.disj(act == lbl for lbl in operator_labels)
        return z3.Implies(
            z3.And(z3.Not(enc.term(term_expr, pre)), z3.Not(by_operator)),
            z3.Or(enc.term(term_expr, post), enc.term(meas, post) < enc.term(meas, pre)),
        )

    parts = [
        _from_k(
            prop,
            pv,
            positive,
            0,
            "",
            "the measure is below 1 in a non-terminal state",
            part="positive",
        ),
        _from_k(
            prop,
            pv,
            decreases,
            1,
            "",
            "a step from a non-terminal state does not decrease the measure",
            part="decreases",
        ),
    ]
    bound_note = ""
    if prop.within is not None:
        bound = pv.base.check(1, [enc.term(meas, pv.base.state(0)) > prop.within])
        if bound.result == z3.sat:
            trace = pv.base.trace(bound.model, 1, "counterexample")
            parts.append(
                _result(
                    prop,
                    Verdict.REFUTED,
                    f"an initial state has measure above {prop.within}",
                    trace=trace,
                )
            )
        elif bound.result != z3.unsat:
            parts.append(
                _result(prop, Verdict.UNKNOWN, "bound undecided", reason_unknown=bound.reason)
            )
        else:
            bound_note = f" within {prop.within} decisions"
            parts.append(
                _result(
                    prop, Verdict.PROVED, "", parts=(ProofPart("bound", "init", core=bound.core),)
                )
            )
    for part in parts:
        if part.verdict is Verdict.REFUTED:
            return part
    for part in parts:
        if part.verdict is Verdict.UNKNOWN:
            return part
    core = tuple(sorted(set().union(*(set(part.core) for part in parts))))
    return _result(
        prop,
        Verdict.PROVED,
        f"every run reaches a terminal state{bound_note} (ranking function {to_text(meas)})",
        core=core,
        k=max((r.k or 0) for r in parts),
        parts=tuple(h for r in parts for h in r.parts),
    )


def check_step(pv: Prover, prop: Property) -> PropertyResult:
    assert prop.condition is not None
    enc, rel = pv.enc, prop.condition

    def q(p: _Path, i: int) -> Any:
        body = enc.term(rel, p.state(i), p.state(i + 1))
        if prop.function is not None:
            return z3.Implies(p.action(i) == enc.label_of[prop.function], body)
        return body

    return _from_k(prop, pv, q, 1, "holds across every reachable step", "violated by a step")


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
        return _result(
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
        core = tuple(sorted(_track_name(pv, c) for c in solver.unsat_core()))
        return _result(
            prop,
            Verdict.PROVED,
            f"from every state where '{prop.texts.get('when', '')}', {what} within {k} step(s)",
            core=core,
            depth=k,
            parts=(ProofPart("main", "recovery", depth=k, core=core),),
        )
    if res != z3.sat:
        why = solver.reason_unknown()
        return _result(prop, Verdict.UNKNOWN, f"undecided: {why}", reason_unknown=why)
    state = enc.state_values(solver.model(), "rc0")
    return _result(
        prop,
        Verdict.REFUTED,
        f"from a state where '{prop.texts.get('when', '')}', no run of at most {k} "
        f"{prop.function} step(s) restores readiness",
        trace=_recovery_attempt(pv, prop, state),
    )


def _recovery_attempt(pv: Prover, prop: Property, state: Mapping[str, object]) -> Trace:
    """The degraded state, and (when the function is enabled) one run of it that fails."""
    from medvla_safety.expr.to_z3 import literal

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
            if not pv.spec.compiled_guards[prop.function](_gate_view(pv, state))
            else f"{prop.function} has no next state the environment allows from s0"
        )
    else:
        lines.append(f"one such run: {' → '.join([prop.function] * ran)} (s0 … s{ran})")
    return Trace("counterexample", tuple(steps), False, tuple(lines), hidden)


_CHECKS: dict[str, Callable[[Prover, Property], PropertyResult]] = {
    "invariant": check_invariant,
    "action": check_action,
    "always_enabled": check_always_enabled,
    "latch": check_latch,
    "live": check_live,
    "reachable": check_reachable,
    "terminates": check_terminates,
    "step": check_step,
    "recovery": check_recovery,
}


def check_property(pv: Prover, prop: Property) -> PropertyResult:
    """Check one property of the spec."""
    return pv.timed(prop, lambda: _CHECKS[prop.kind](pv, prop))


def _wf(pid: str, verdict: Verdict, message: str, **kw: Any) -> PropertyResult:
    return PropertyResult(pid, "well-formed", verdict, message, **kw)


def _gate_view(pv: Prover, state: Mapping[str, object]) -> dict[str, object]:
    from fractions import Fraction

    out: dict[str, object] = {}
    for n, v in pv.spec.variables.items():
        if v.kind == "hidden":
            continue
        val = state[n]
        out[n] = float(val) if isinstance(val, Fraction) else val
    return out


def wf_assumptions(pv: Prover) -> PropertyResult:
    solver = make_solver(pv.options, pv.enc.ctx)
    pv.enc.assert_named(solver, pv.enc.state_facts(pv.enc.vars("wf")))
    res = z3_terms.check(solver, list(pv.enc.tracks.values()))
    if res == z3.sat:
        return _wf(
            "wf:assumptions-consistent",
            Verdict.PROVED,
            "the domains and assumptions admit at least one state",
            parts=(ProofPart("main", "sat"),),
        )
    if res == z3.unsat:
        core = tuple(sorted(_track_name(pv, c) for c in solver.unsat_core()))
        return _wf(
            "wf:assumptions-consistent",
            Verdict.REFUTED,
            f"no state satisfies the domains and assumptions ({', '.join(core)}); every "
            "property would hold vacuously",
            core=core,
        )
    return _wf(
        "wf:assumptions-consistent",
        Verdict.UNKNOWN,
        "undecided",
        reason_unknown=solver.reason_unknown(),
    )


def wf_init(pv: Prover) -> PropertyResult:
    r = pv.base.check(1, [])
    if r.result == z3.sat:
        return _wf(
            "wf:init-satisfiable",
            Verdict.PROVED,
            "an initial state exists",
            trace=pv.base.trace(r.model, 1, "witness"),
            parts=(ProofPart("main", "witness", depth=0),),
        )
    if r.result == z3.unsat:
        return _wf(
            "wf:init-satisfiable",
            Verdict.REFUTED,
            f"no initial state exists ({', '.join(r.core)}); every property would hold vacuously",
            core=r.core,
        )
    return _wf("wf:init-satisfiable", Verdict.UNKNOWN, "undecided", reason_unknown=r.reason)


def wf_effects(pv: Prover) -> PropertyResult:
    enc, spec = pv.enc, pv.spec

    # per reachable state: whenever an action is enabled its effects stay in the domains
    def q(p: _Path, i: int) -> Any:
        s = p.state(i)
        conds = []
        for action in spec.actions:
            obligations = []
            for e in action.effects:
                v = spec.variables[e.var]
                if v.type.kind not in (Kind.INT, Kind.REAL):
                    continue
                values = [enc.term(x, s) for x in e.exprs]
                if e.kind in ("set", "one_of"):
                    obligations += [enc.in_domain(v, x) for x in values]
                elif e.kind == "between":
                    lo, hi = values
                    obligations.append(
                        z3.And(
                            lo <= hi,
                            enc.in_domain(v, z3.If(lo >= _lo(enc, v), lo, _lo(enc, v))),
                            z3.If(lo >= _lo(enc, v), lo, _lo(enc, v)) <= hi,
                        )
                    )
            if obligations:
                conds.append(z3.Implies(enc.guard(action, s), z3.And(*obligations)))
        return enc.conj(conds)

    prop = Property(id="wf:effects-in-domain", kind="well-formed")
    r = _from_k(
        prop,
        pv,
        q,
        0,
        "every effect keeps its variable in its domain",
        "an effect leaves its variable's domain",
    )
    return r


def _lo(enc: Any, v: Any) -> Any:
    from fractions import Fraction

    from medvla_safety.expr.to_z3 import literal

    return literal(v.lo if v.type.kind is Kind.INT else Fraction(v.lo), v.type, enc.enums)


def _post_components(
    pv: Prover, mid: dict[str, Any], post: dict[str, Any]
) -> list[tuple[list[str], list[Any]]]:
    """The constraints on the next state, split into groups that share no variable.

    ``exists post: C1 and C2`` equals ``(exists p1: C1) and (exists p2: C2)`` when C1 and C2
    mention disjoint parts p1, p2 of the next state, so each group is checked on its own.
    """
    from medvla_safety.expr.check import state_vars

    enc, spec = pv.enc, pv.spec
    items: list[tuple[set[str], Any]] = []
    for name, v in spec.variables.items():
        if v.kind == "controlled":
            items.append(({name}, post[name] == mid[name]))
        if v.lo is not None:
            items.append(({name}, enc.in_domain(v, post[name])))
    for rule in spec.environment:
        if rule.transition:
            names = {n for n, nxt in state_vars(rule.expr) if nxt}
            items.append((names, enc.term(rule.expr, mid, post)))
    for a in spec.assumptions:
        items.append(({n for n, _ in state_vars(a.expr)}, enc.term(a.expr, post)))
    parent = {n: n for n in spec.variables}

    def find(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for names, _ in items:
        ordered = sorted(names)
        for other in ordered[1:]:
            parent[find(other)] = find(ordered[0])
    groups: dict[str, tuple[list[str], list[Any]]] = {}
    for name in spec.variables:
        groups.setdefault(find(name), ([], []))[0].append(name)
    for names, c in items:
        if names:
            groups[find(sorted(names)[0])][1].append(c)
    return [g for g in groups.values() if g[1]]


def wf_environment(pv: Prover) -> PropertyResult:
    """Every step can complete: for each enabled action, some next state satisfies the rules."""
    enc = pv.enc
    solver = make_solver(pv.options, pv.enc.ctx)
    pre, mid = enc.vars("tp"), enc.vars("tm")
    act = enc.label("tp")
    enc.assert_named(solver, enc.state_facts(pre))
    for lemma_name, expr in pv.ind.lemmas:
        enc.assert_named(solver, [(f"lemma:{lemma_name}", enc.term(expr, pre))])
    for a in pv.spec.actions:
        for clause_name, c in enc.guard_clauses(a, pre):
            enc.assert_named(solver, [(clause_name, z3.Implies(act == enc.label_of[a.label], c))])
    enc.assert_named(solver, enc.effects(pre, act, mid))
    post = enc.vars("tq")
    pid = "wf:steps-complete"
    hidden = tuple(n for n, v in pv.spec.variables.items() if v.kind == "hidden")
    undecided: list[str] = []
    for names, constraints in _post_components(pv, mid, post):
        solver.push()
        try:
            bound = [post[n] for n in names]
            exists = z3.Exists(bound, enc.conj(constraints))
            # eliminate the quantifier first (linear real arithmetic admits it), so the
            # incremental solver sees a quantifier-free condition on the intermediate state;
            # every tactic bounded (z3's qe alone ran minutes on some specs), qe2 first
            exists = eliminate(enc, exists, pv.options.timeout_ms)
            solver.add(z3.Not(exists))
            res = z3_terms.check(solver, list(enc.tracks.values()))
            if res == z3.sat:
                model = solver.model()
                state = enc.state_values(model, "tp")
                label = enc.label_value(model, "tp")
                from medvla_safety.prove.results import TraceStep

                trace = Trace(
                    "counterexample",
                    (TraceStep(0, state, label),),
                    False,
                    (
                        f"{label} is enabled here but no next value of {', '.join(names)} "
                        "satisfies the environment rules, domains and assumptions",
                    ),
                    hidden,
                )
                return _wf(
                    pid,
                    Verdict.REFUTED,
                    f"{label} can be blocked: no next state exists for {', '.join(names)}",
                    trace=trace,
                )
            if res != z3.unsat:
                undecided.append(f"{', '.join(names)}: {solver.reason_unknown()}")
        finally:
            solver.pop()
    if undecided:
        return _wf(
            pid,
            Verdict.UNKNOWN,
            "undecided (quantified check)",
            reason_unknown="; ".join(undecided),
        )
    lemmas = tuple(sorted(f"lemma:{name}" for name, _ in pv.ind.lemmas))
    return _wf(
        pid,
        Verdict.PROVED,
        "from every state, every enabled action has a next state the environment "
        "allows (no step is blocked, so no property holds vacuously)",
        parts=(ProofPart("main", "steps-complete", core=lemmas),),
    )


def well_formedness(pv: Prover) -> list[Callable[[], PropertyResult]]:
    """The built-in checks, in order; each returns a result."""
    return [
        lambda: wf_assumptions(pv),
        lambda: wf_init(pv),
        lambda: wf_effects(pv),
    ]


def well_formedness_after(pv: Prover) -> list[Callable[[], PropertyResult]]:
    """Built-in checks that use the lemmas proved by the properties."""
    return [lambda: wf_environment(pv)]
