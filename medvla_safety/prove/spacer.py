"""An engine that finds inductive invariants itself: Z3's Spacer over constrained Horn clauses.

k-induction proves a property only if it is k-inductive for a small k (or made so by the
lemmas a person wrote). Spacer (IC3/PDR for Horn clauses) searches for an inductive
strengthening instead. For a property Q of one state (span 0) or one step (span 1):

    Inv(s)  <-  init(s) and facts(s)
    Inv(s') <-  Inv(s) and lemmas(s) and step(s, m, s')
    false   <-  Inv(s) and lemmas(s) [and step(s, m, s')] and not Q

When the query is unsatisfiable, the interpretation Spacer gives ``Inv`` is an inductive
invariant that implies Q. It is written as SMT-LIB text over the state variables (``|x|``,
enum members as ``|E.type.member|``, the certify checker's vocabulary) so that the certificate
carries it and cvc5 re-checks initiation, consecution and the property obligation.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from fractions import Fraction
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.prove.encoding import Encoding, Named

__all__ = ["find_invariant", "to_smtlib"]

_OPS = {
    z3.Z3_OP_AND: "and",
    z3.Z3_OP_OR: "or",
    z3.Z3_OP_NOT: "not",
    z3.Z3_OP_IMPLIES: "=>",
    z3.Z3_OP_XOR: "xor",
    z3.Z3_OP_EQ: "=",
    z3.Z3_OP_DISTINCT: "distinct",
    z3.Z3_OP_ITE: "ite",
    z3.Z3_OP_LE: "<=",
    z3.Z3_OP_GE: ">=",
    z3.Z3_OP_LT: "<",
    z3.Z3_OP_GT: ">",
    z3.Z3_OP_ADD: "+",
    z3.Z3_OP_SUB: "-",
    z3.Z3_OP_UMINUS: "-",
    z3.Z3_OP_MUL: "*",
    z3.Z3_OP_DIV: "/",
    z3.Z3_OP_IDIV: "div",
    z3.Z3_OP_MOD: "mod",
    z3.Z3_OP_TO_REAL: "to_real",
    z3.Z3_OP_TO_INT: "to_int",
}


class Unprintable(ValueError):
    """The invariant uses an operator outside the checker's vocabulary."""


def _number(q: Fraction, is_int: bool) -> str:
    from medvla_safety.certify.smtlib import real_literal

    if is_int:
        return f"(- {-q.numerator})" if q < 0 else str(q.numerator)
    return real_literal(q)


def to_smtlib(e: Any, names: list[str]) -> str:
    """Spacer's interpretation (over de Bruijn variables, one per state variable) as text."""
    if z3.is_var(e):
        return f"|{names[z3.get_var_index(e)]}|"
    if z3.is_true(e):
        return "true"
    if z3.is_false(e):
        return "false"
    if z3.is_int_value(e):
        return _number(Fraction(e.as_long()), True)
    if z3.is_rational_value(e):
        return _number(Fraction(e.as_fraction()), False)
    if not z3.is_app(e):
        raise Unprintable(f"cannot write {e.sexpr()}")
    kind = e.decl().kind()
    if kind == z3.Z3_OP_DT_CONSTRUCTOR and e.num_args() == 0:
        return f"|E.{e.sort().name()}.{e.decl().name()}|"
    if kind == z3.Z3_OP_DT_IS and e.num_args() == 1:
        found = re.fullmatch(r"\(_ is \|?([^|)]+)\|?\)", e.decl().sexpr())
        if found is None:
            raise Unprintable(f"cannot write tester {e.decl().sexpr()}")
        arg = e.arg(0)
        return f"(= {to_smtlib(arg, names)} |E.{arg.sort().name()}.{found.group(1)}|)"
    op = _OPS.get(kind)
    if op is None:
        raise Unprintable(f"cannot write operator {e.decl().name()}")
    args = " ".join(to_smtlib(e.arg(i), names) for i in range(e.num_args()))
    return f"({op} {args})"


def find_invariant(
    enc: Encoding,
    lemmas: list[tuple[str, Any]],
    violation: Callable[[dict[str, Any], dict[str, Any], Any], Any],
    span: int,
    timeout_ms: int,
) -> tuple[str | None, tuple[str, ...], str | None] | None:
    """An inductive invariant proving the property, or None when Spacer finds none.

    Args:
        enc: The spec's encoding.
        lemmas: Proved invariants ``(name, expr)`` assumed in every state.
        violation: ``violation(pre, post, action)``: the negated property (``post`` and
            ``action`` only matter for span 1).
        span: 0 for a state property, 1 for a step property.
        timeout_ms: Spacer's time limit.

    Returns:
        ``(invariant text or None if it cannot be written, core, note)``; None when unproved.
    """
    spec, ctx = enc.spec, enc.ctx
    names = list(spec.variables)
    pre, mid, post = enc.vars("chc0"), enc.vars("chcm"), enc.vars("chc1")
    act = enc.label("chc0")
    inv = z3.Function("Inv", *[pre[n].sort() for n in names], z3.BoolSort(ctx))
    fp = z3.Fixedpoint(ctx=ctx)
    fp.set(engine="spacer")
    fp.set("timeout", timeout_ms)
    fp.register_relation(inv)
    fp.declare_var(*pre.values(), *mid.values(), *post.values(), act)
    used: set[str] = set()

    def plain(named: list[Named]) -> list[Any]:
        used.update(n for n, _ in named if n is not None)
        return [c for _, c in named]

    lemma_terms = plain([(f"lemma:{n}", enc.term(x, pre)) for n, x in lemmas])
    step = plain(enc.step("chc0", "chcm", "chc1"))
    fp.rule(inv(*[pre[n] for n in names]), plain(enc.state_facts(pre)) + plain(enc.init(pre)))
    fp.rule(inv(*[post[n] for n in names]), [inv(*[pre[n] for n in names]), *lemma_terms, *step])
    body = [inv(*[pre[n] for n in names]), *lemma_terms, *(step if span else [])]
    try:
        res = fp.query(z3.And(*body, violation(pre, post, act)))
    except z3.Z3Exception:
        return None
    if res != z3.unsat:
        return None
    core = tuple(sorted(used))
    try:
        return to_smtlib(fp.get_cover_delta(-1, inv), names), core, None
    except Unprintable as exc:
        return None, core, str(exc)
