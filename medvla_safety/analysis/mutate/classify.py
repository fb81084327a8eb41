"""Classification of a mutant: what it changes (design, requirement, assumption) and how."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from medvla_safety.analysis.mutate.records import Category
from medvla_safety.runtime.expr.nodes import Expr
from medvla_safety.runtime.expr.text import to_text


def guard_text(requires: Any) -> str:
    """A function's ``requires`` (a text or a list of clauses) as one conjunction."""
    items = requires if isinstance(requires, list) else [requires]
    texts = [i if isinstance(i, str) else i.get("expr", "true") for i in items]
    return " and ".join(f"({t})" for t in texts)


def guard_direction(original: Any, mutant: Any) -> str:
    """How a mutant's guards relate to the original's, over every state in the domains.

    Returns ``stricter`` (every mutated guard implies the original: the mutant only removes
    behaviour, which no safety property can object to), ``looser`` (some mutated guard allows
    a state the original forbids), ``changed`` (both), ``same`` (the guards are equivalent) or
    ``unknown`` (the solver could not tell).
    """
    from medvla_safety._z3 import z3
    from medvla_safety.analysis.prove.encoding import Encoding
    from medvla_safety.analysis.prove.solver import SolverOptions, make_solver

    def texts(spec: Any) -> dict[str, str]:
        return {
            n: to_text(a.guard, expand=True, constants_as_values=True)
            for n, a in spec.functions.items()
        }

    if texts(original) == texts(mutant):
        return "same"  # the same guards, written out in full: no solver needed
    enc_o, enc_m = Encoding(original), Encoding(mutant)
    # one context: translate the mutant's terms over the original's variables
    ctx = enc_o.ctx
    s = enc_o.vars("g")
    facts = [c for _, c in enc_o.state_facts(s)]
    looser = stricter = False
    for name in original.function_names:
        if name not in mutant.functions:
            continue
        g_o = enc_o.guard(original.functions[name], s)
        m_terms = enc_m.vars("g")
        g_m = enc_m.guard(mutant.functions[name], m_terms)
        g_m = z3.substitute(
            g_m.translate(ctx), *[(m_terms[n].translate(ctx), s[n]) for n in s if n in m_terms]
        )
        for claim, flag in (
            (z3.And(g_m, z3.Not(g_o)), "looser"),
            (z3.And(g_o, z3.Not(g_m)), "stricter"),
        ):
            solver = make_solver(SolverOptions(timeout_ms=2000), ctx)
            solver.add(*facts, claim)
            res = solver.check()
            if res == z3.unknown:
                return "unknown"
            if res == z3.sat:
                if flag == "looser":
                    looser = True
                else:
                    stricter = True
    if looser and stricter:
        return "changed"
    return "looser" if looser else ("stricter" if stricter else "same")


def parts_of(spec: Any) -> dict[str, str]:
    """The spec's design, assumptions and requirement as text (constants written as values)."""

    def t(e: Expr | None) -> str:
        return "" if e is None else to_text(e, expand=True, constants_as_values=True)

    design: list[Any] = [t(c.expr) for c in spec.init]
    assumption: list[Any] = [(r.id, t(r.expr)) for r in spec.environment]
    assumption += [(a.id, t(a.expr)) for a in spec.assumptions]
    for n, v in spec.variables.items():
        (design if v.kind == "controlled" else assumption).append((n, v.lo, v.hi))
    for a in spec.actions:
        design.append((a.label, t(a.guard)))
        for e in a.effects:
            part = assumption if spec.variables[e.var].kind == "hidden" else design
            part.append((a.label, e.var, e.kind, tuple(t(x) for x in e.exprs)))
    requirement = [
        (
            p.id,
            p.kind,
            t(p.condition),
            t(p.measure),
            t(p.restores),
            p.within,
            p.function,
            p.functions,
            p.allowed,
            p.cleared_by,
            p.flag,
            p.depth,
            getattr(p, "during_execution", False),
        )
        for p in spec.properties
    ]
    # the time base and the shield are not in the transition system: what reads them (the
    # during_execution proofs, the shield's derived properties, the gate) is proved apart
    beyond = {part: repr(getattr(spec, attr, None)) for part, attr in BEYOND.items()}
    shield = getattr(spec, "shield", None)
    if shield is not None:  # a continues rule's condition is its derived property's too
        rules = tuple(dataclasses.replace(r, requires=None, requires_text="") for r in shield.rules)
        shield = dataclasses.replace(shield, rules=rules)
    return {
        "core": repr(design),
        "shield_mapping": repr(shield),
        "design": repr((design, tuple(beyond.values()))),
        "assumption": repr(assumption),
        "requirement": repr(requirement),
        **beyond,
        **{f"property:{r[0]}": repr(r) for r in requirement},
    }


BEYOND = {"time": "timing", "shield": "shield"}
"""The compiled spec's parts outside the transition system the equivalence proofs compare
(part -> attribute of the spec). A mutant of them counts as a design mutant."""


def category_of(original: Any, mutant: Any) -> Category:
    """What a mutant changes: the design, only the assumptions, only the requirement, nothing.

    The design is the guards, the initial condition, controlled domains and the effects on
    gate-visible variables; the assumptions are the environment rules, the assumptions
    (perception bounds), the domains of observed and hidden variables and the effects on
    hidden variables (the world's response); the requirement is the properties. Each is
    compared as text with constants and definitions written out.
    """
    return category_between(parts_of(original), parts_of(mutant))


def category_between(a: Mapping[str, str], b: Mapping[str, str]) -> Category:
    """:func:`category_of` from the two specs' :func:`parts_of`."""
    for part in ("design", "assumption", "requirement"):
        if a[part] != b[part]:
            return part
    return "identical"


def change_note(
    original: Any, mutant: Any, operator: str, description: str, category: str, status: str
) -> tuple[str, str]:
    """(what the mutant changes, a note for the reviewer)."""
    if category == "requirement":
        if status == "killed":
            return "stricter requirement", "the design no longer meets the changed requirement"
        return (
            "weakened requirement constant",
            "the requirement changed and the design still meets it (weaker, or not binding)",
        )
    if category == "assumption":
        what = {
            "drop-rule": "dropped environment rule",
            "drop-effect": "dropped effect on a hidden variable (the world's response)",
        }.get(operator, "changed world assumption")
        if status == "killed":
            return what, "a proof relies on this assumption"
        return what, "no property relies on this assumption about the world"
    if operator == "drop-effect":
        return "dropped effect", f"{description}: REVIEW, no property depends on this effect"
    if operator == "clear-latch":
        return "latch cleared by a function", "REVIEW: no property catches it"
    if status == "killed":
        # a killed mutant needs no review: its guard direction is not worth the queries
        return {
            "drop-clause": "looser guard",
            "drop-conjunct": "changed guard",
            "dead-guard": "function never enabled",
        }.get(operator, "changed guard or constant"), ""
    try:
        direction = guard_direction(original, mutant)
    except Exception as exc:  # a label is advice; it never fails the analysis
        return "not classified", f"not classified ({type(exc).__name__})"
    label = {
        "stricter": "tighter guard",
        "looser": "looser guard",
        "changed": "changed guard (looser and tighter)",
        "same": "changed effect (guards unchanged)",
    }.get(direction, "guard change not classified")
    if direction == "stricter":
        note = "stricter guards only: it removes behaviour no safety property objects to; REVIEW"
    elif direction == "looser":
        note = "LOOSER guards that no property catches: REVIEW the properties"
    else:
        note = f"{label}: REVIEW"
    return label, note
