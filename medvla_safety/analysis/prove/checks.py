"""One check per property kind, dispatched by :func:`check_property`.

Recovery is in :mod:`.recovery`, the built-in well-formedness checks (``wf:``) in
:mod:`.wellformed`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove.engine import Prover, _Path
from medvla_safety.analysis.prove.outcomes import from_k, gate_view, result_of, track_name
from medvla_safety.analysis.prove.recovery import check_recovery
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
from medvla_safety.runtime.spec.compiled import Property, Spec

__all__ = ["check_property", "lemma_of"]


def lemma_of(spec: Spec, prop: Property) -> Expr | None:
    """The state invariant a PROVED property contributes as a lemma (None: not a state one)."""
    from medvla_safety.runtime.expr.nodes import BOOL, And, Implies, Not, Var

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
    r = from_k(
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

    r = from_k(prop, pv, q, 0, ok, bad, explain, negated, spacer=spacer)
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
    from medvla_safety.runtime.expr.text import show_value
    from medvla_safety.runtime.expr.to_z3 import literal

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
    r = from_k(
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
        enabled = [a.name for a in others if pv.spec.compiled_guards[a.name](gate_view(pv, s))]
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
        from_k(prop, pv, blocked, 0, "", "", explain_blocked, blocked_negated, "blocked"),
        from_k(prop, pv, holds, 1, "", "", explain_holds, part="holds"),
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
            return result_of(prop, Verdict.REFUTED, what, trace=r.trace, k=r.k)
    for r in parts:
        if r.verdict is Verdict.UNKNOWN:
            return r
    blocked_expr = lemma_of(spec, prop)
    assert blocked_expr is not None
    pv.lemma(prop.id, blocked_expr)
    core = tuple(sorted(set(parts[0].core) | set(parts[1].core)))
    ks = [r.k for r in parts if r.k is not None]
    return result_of(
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
            core = sorted(clause_lits.get(str(c), track_name(pv, c)) for c in solver.unsat_core())
        why_not = solver.reason_unknown() if res != z3.sat and res != z3.unsat else ""
        solver.pop()
        if res == z3.unsat:
            problems.append(f"{name}: contradictory guard ({', '.join(core)} cannot all hold)")
            continue
        if res != z3.sat:
            unknown.append(f"{name}: {why_not}")
            continue
        hints.append(ProofPart(name=f"satisfiable:{name}", method="sat"))

        # 2. enabled in some reachable state
        def enabled(p: _Path, i: int, a: Any = action) -> Any:
            return enc.guard(a, p.state(i))

        verdict, trace, found, why = pv.find(enabled, depth)
        if trace is not None:
            witnesses[name] = trace
            hints.append(ProofPart(name=f"witness:{name}", method="witness", depth=found))
            continue
        if verdict is Verdict.PROVED:
            problems.append(f"{name}: dead (never enabled in any reachable state; proved)")
        else:
            unknown.append(f"{name}: not enabled within depth {depth} ({why})")
    if problems:
        return result_of(
            prop,
            Verdict.REFUTED,
            "; ".join(problems),
            witnesses=witnesses,
            depth=depth,
            trace=first_trace,
        )
    if unknown:
        return result_of(
            prop,
            Verdict.UNKNOWN,
            "; ".join(unknown),
            witnesses=witnesses,
            depth=depth,
            reason_unknown="; ".join(unknown),
        )
    longest = max((len(t.steps) - 1 for t in witnesses.values()), default=0)
    return result_of(
        prop,
        Verdict.PROVED,
        f"every function is enabled in some reachable state (witnesses within "
        f"{longest} step(s)); no guard is contradictory",
        witnesses=witnesses,
        depth=depth,
        parts=tuple(hints),
    )


def check_reachable(pv: Prover, prop: Property) -> PropertyResult:
    assert prop.condition is not None
    depth = prop.depth if prop.depth is not None else pv.options.bmc_depth
    verdict, trace, found, why = pv.find(pv.state_q(prop.condition), depth)
    if trace is not None:
        return result_of(
            prop,
            Verdict.PROVED,
            f"reachable in {found} step(s): {' → '.join(trace.actions) or 'initially'}",
            trace=trace,
            depth=found,
            parts=(ProofPart(name="witness", method="witness", depth=found),),
        )
    if verdict is Verdict.PROVED:
        return result_of(
            prop,
            Verdict.REFUTED,
            "the goal is unreachable: its negation is an invariant (proved)",
            depth=depth,
        )
    return result_of(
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
        from_k(
            prop,
            pv,
            positive,
            0,
            "",
            "the measure is below 1 in a non-terminal state",
            part="positive",
        ),
        from_k(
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
                result_of(
                    prop,
                    Verdict.REFUTED,
                    f"an initial state has measure above {prop.within}",
                    trace=trace,
                )
            )
        elif bound.result != z3.unsat:
            parts.append(
                result_of(prop, Verdict.UNKNOWN, "bound undecided", reason_unknown=bound.reason)
            )
        else:
            bound_note = f" within {prop.within} decisions"
            parts.append(
                result_of(
                    prop,
                    Verdict.PROVED,
                    "",
                    parts=(ProofPart(name="bound", method="init", core=bound.core),),
                )
            )
    for part in parts:
        if part.verdict is Verdict.REFUTED:
            return part
    for part in parts:
        if part.verdict is Verdict.UNKNOWN:
            return part
    core = tuple(sorted(set().union(*(set(part.core) for part in parts))))
    return result_of(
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

    return from_k(prop, pv, q, 1, "holds across every reachable step", "violated by a step")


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
    r = pv.timed(prop, lambda: _CHECKS[prop.kind](pv, prop))
    if r.verdict is Verdict.PROVED:
        pv.proved.add(prop.id)
    return r
