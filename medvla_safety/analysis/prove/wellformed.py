"""The built-in well-formedness checks (``wf:``): assumptions, init, effects, environment."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove import recovery
from medvla_safety.analysis.prove.engine import Prover, _Path
from medvla_safety.analysis.prove.outcomes import from_k, track_name
from medvla_safety.analysis.prove.results import ProofPart, PropertyResult, Trace, Verdict
from medvla_safety.analysis.prove.solver import make_solver
from medvla_safety.runtime.expr import z3_terms
from medvla_safety.runtime.expr.nodes import Kind
from medvla_safety.runtime.spec.compiled import Property


def _wf(pid: str, verdict: Verdict, message: str, **kw: Any) -> PropertyResult:
    return PropertyResult(pid, "well-formed", verdict, message, **kw)


def wf_assumptions(pv: Prover) -> PropertyResult:
    """``wf:assumptions-consistent``: the domains and assumptions admit at least one state."""
    solver = make_solver(pv.options, pv.enc.ctx)
    pv.enc.assert_named(solver, pv.enc.state_facts(pv.enc.vars("wf")))
    res = z3_terms.check(solver, list(pv.enc.tracks.values()))
    if res == z3.sat:
        return _wf(
            "wf:assumptions-consistent",
            Verdict.PROVED,
            "the domains and assumptions admit at least one state",
            parts=(ProofPart(name="main", method="sat"),),
        )
    if res == z3.unsat:
        core = tuple(sorted(track_name(pv, c) for c in solver.unsat_core()))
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
    """``wf:init-satisfiable``: an initial state exists."""
    r = pv.base.check(1, [])
    if r.result == z3.sat:
        return _wf(
            "wf:init-satisfiable",
            Verdict.PROVED,
            "an initial state exists",
            trace=pv.base.trace(r.model, 1, "witness"),
            parts=(ProofPart(name="main", method="witness", depth=0),),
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
    """``wf:effects-in-domain``: an enabled function's effects stay in their domains."""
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
    r = from_k(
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

    from medvla_safety.runtime.expr.to_z3 import literal

    return literal(v.lo if v.type.kind is Kind.INT else Fraction(v.lo), v.type, enc.enums)


def _post_components(
    pv: Prover, mid: dict[str, Any], post: dict[str, Any]
) -> list[tuple[list[str], list[Any]]]:
    """The constraints on the next state, split into groups that share no variable.

    ``exists post: C1 and C2`` equals ``(exists p1: C1) and (exists p2: C2)`` when C1 and C2
    mention disjoint parts p1, p2 of the next state, so each group is checked on its own.
    """
    from medvla_safety.runtime.expr.check import state_vars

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
            exists = recovery.eliminate(enc, exists, pv.options.timeout_ms)
            solver.add(z3.Not(exists))
            res = z3_terms.check(solver, list(enc.tracks.values()))
            if res == z3.sat:
                model = solver.model()
                state = enc.state_values(model, "tp")
                label = enc.label_value(model, "tp")
                from medvla_safety.analysis.prove.results import TraceStep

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
        parts=(ProofPart(name="main", method="steps-complete", core=lemmas),),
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
