"""An engine that finds inductive invariants itself: Z3's Spacer over constrained Horn clauses.

k-induction proves a property only if it is k-inductive for a small k (or made so by the
lemmas a person wrote). Spacer (IC3/PDR for Horn clauses) searches for an inductive
strengthening instead. For a property Q of one state (span 0) or one step (span 1):

    Inv(s)  <-  init(s) and facts(s)
    Inv(s') <-  Inv(s) and lemmas(s) and step(s, m, s')
    false   <-  Inv(s) and lemmas(s) [and step(s, m, s')] and not Q

When the query is unsatisfiable, the interpretation Spacer gives ``Inv`` is an inductive
invariant that implies Q. It is translated (:func:`to_expr`) into the spec's own expression
language over a closed set of operators, type-checked against the spec and written as that
language's text, so that the certificate carries it and cvc5 re-checks initiation, consecution
and the property obligation from the checker's own SMT-LIB. An invariant that uses anything
outside that set (``div``, ``mod``, ``to_int``, a quantifier, non-linear terms), or is longer
than the language allows, is not written: the part is left without an invariant, which the
checker reports as trusted (not re-checked), never as re-checked.
"""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Literal

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove.encoding import Encoding, Named
from medvla_safety.errors import SpecError
from medvla_safety.runtime.expr.check import check
from medvla_safety.runtime.expr.nodes import (
    And,
    Arith,
    Cmp,
    EnumLit,
    Expr,
    Implies,
    Ite,
    Lit,
    Name,
    Neg,
    Not,
    Or,
)
from medvla_safety.runtime.expr.text import to_text

if TYPE_CHECKING:
    from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["Untranslatable", "find_invariant", "invariant_text", "to_expr"]


class Untranslatable(ValueError):
    """The invariant uses an operator the spec's expression language does not have."""


_CMP: dict[int, Literal["<", "<=", ">", ">="]] = {
    z3.Z3_OP_LE: "<=",
    z3.Z3_OP_GE: ">=",
    z3.Z3_OP_LT: "<",
    z3.Z3_OP_GT: ">",
}
_ARITH: dict[int, Literal["+", "-", "*", "/"]] = {
    z3.Z3_OP_ADD: "+",
    z3.Z3_OP_SUB: "-",
    z3.Z3_OP_MUL: "*",
    z3.Z3_OP_DIV: "/",
}


def _fold(op: Literal["+", "-", "*", "/"], args: list[Expr]) -> Expr:
    out = args[0]
    for a in args[1:]:
        out = Arith(op, out, a)
    return out


def _member(e: Any) -> str:
    """The enum member a nullary constructor or a recogniser names."""
    decl, sort = e.decl(), e.sort() if e.num_args() == 0 else e.arg(0).sort()
    for i in range(sort.num_constructors()):
        if decl.kind() == z3.Z3_OP_DT_CONSTRUCTOR and sort.constructor(i).eq(decl):
            return str(sort.constructor(i).name())
        if decl.kind() == z3.Z3_OP_DT_IS and sort.recognizer(i).eq(decl):
            return str(sort.constructor(i).name())
    raise Untranslatable(f"cannot name the enum member of {e.sexpr()}")


def to_expr(e: Any, names: list[str]) -> Expr:
    """Spacer's interpretation as a surface AST of the spec's expression language.

    ``e`` is over de Bruijn variables, one per state variable, named by ``names``.

    The closed set: variables, Boolean, integer and rational literals, enum members and
    recognisers, ``and``/``or``/``not``/``=>``/``xor``, ``=``/``distinct``, ``ite``, the
    orderings, ``+``/``-``/``*``/``/`` and ``to_real`` (the language promotes integers to
    reals itself). Anything else raises :class:`Untranslatable`.
    """
    if z3.is_quantifier(e):
        raise Untranslatable("cannot translate a quantifier")
    if z3.is_var(e):
        return Name(names[z3.get_var_index(e)])
    if z3.is_true(e) or z3.is_false(e):
        return Lit(z3.is_true(e))
    if z3.is_int_value(e):
        return Lit(int(e.as_long()))
    if z3.is_rational_value(e):
        q = Fraction(e.as_fraction())
        return Lit(q.numerator if q.denominator == 1 else q)
    if not z3.is_app(e):
        raise Untranslatable(f"cannot translate {e.sexpr()[:60]}")
    kind, n = e.decl().kind(), e.num_args()
    args = [e.arg(i) for i in range(n)]
    if kind == z3.Z3_OP_DT_CONSTRUCTOR and n == 0:
        return EnumLit(_member(e))
    if kind == z3.Z3_OP_DT_IS and n == 1:
        return Cmp("==", to_expr(args[0], names), EnumLit(_member(e)))
    if kind in (z3.Z3_OP_AND, z3.Z3_OP_OR):
        parts = tuple(to_expr(a, names) for a in args)
        if len(parts) < 2:
            return parts[0] if parts else Lit(kind == z3.Z3_OP_AND)
        return And(parts) if kind == z3.Z3_OP_AND else Or(parts)
    if kind == z3.Z3_OP_NOT and n == 1:
        return Not(to_expr(args[0], names))
    if kind == z3.Z3_OP_IMPLIES and n == 2:
        return Implies(to_expr(args[0], names), to_expr(args[1], names))
    if kind == z3.Z3_OP_XOR and n == 2:
        return Cmp("!=", to_expr(args[0], names), to_expr(args[1], names))
    if kind in (z3.Z3_OP_EQ, z3.Z3_OP_DISTINCT) and n >= 2:
        return _equalities(kind == z3.Z3_OP_EQ, args, names)
    if kind == z3.Z3_OP_ITE and n == 3:
        return Ite(*(to_expr(a, names) for a in args))
    if kind in _CMP and n == 2:
        return Cmp(_CMP[kind], to_expr(args[0], names), to_expr(args[1], names))
    if kind in _ARITH and n >= 2:
        return _fold(_ARITH[kind], [to_expr(a, names) for a in args])
    if kind == z3.Z3_OP_UMINUS and n == 1:
        return Neg(to_expr(args[0], names))
    if kind == z3.Z3_OP_TO_REAL and n == 1:
        return to_expr(args[0], names)  # the language promotes an int to a real where needed
    raise Untranslatable(f"the spec language has no operator {e.decl().name()!r}")


def _equalities(eq: bool, args: list[Any], names: list[str]) -> Expr:
    """``=`` (chained) or ``distinct`` (pairwise); an enum ``ite`` is pushed into its branches."""

    def one(a: Any, b: Any) -> Expr:
        for x, y in ((a, b), (b, a)):
            if z3.is_app_of(x, z3.Z3_OP_ITE) and isinstance(x.sort(), z3.DatatypeSortRef):
                c = to_expr(x.arg(0), names)
                return Ite(c, one(x.arg(1), y), one(x.arg(2), y))
        return Cmp("==" if eq else "!=", to_expr(a, names), to_expr(b, names))

    if eq:
        pairs = [(args[i], args[i + 1]) for i in range(len(args) - 1)]
    else:
        pairs = [(args[i], args[j]) for i in range(len(args)) for j in range(i + 1, len(args))]
    parts = tuple(one(a, b) for a, b in pairs)
    return parts[0] if len(parts) == 1 else And(parts)


def invariant_text(e: Any, spec: Spec) -> str:
    """Spacer's interpretation as spec-language text that the certificate reader accepts.

    The text is the one :func:`~medvla_safety.analysis.prove.certificate.invariant_expr` will read:
    translated, type-checked against ``spec``, printed and parsed back.

    Raises:
        Untranslatable: When it cannot be translated, does not type-check, or is longer or
            more deeply nested than the language allows.
    """
    from medvla_safety.analysis.prove.certificate import invariant_expr, invariant_scope
    from medvla_safety.errors import CertificateError

    try:
        typed = check(to_expr(e, list(spec.variables)), invariant_scope(spec))
        text = to_text(typed)
        invariant_expr(text, spec)
    except (SpecError, CertificateError, RecursionError) as exc:
        raise Untranslatable(str(exc)) from None
    return text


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
        ``(invariant in the spec's expression language, or None if it cannot be written;
        core; note saying why not)``; None when unproved.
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
    why = ""
    picks: tuple[Callable[[], Any], ...] = (
        lambda: _solution(fp, inv, len(names)),
        lambda: fp.get_cover_delta(-1, inv),
    )
    for pick in picks:
        try:  # the solution first; the level -1 cover where it cannot be written
            return invariant_text(pick(), spec), core, None
        except (Untranslatable, z3.Z3Exception) as exc:
            why = why or str(exc)
    return None, core, why


def _solution(fp: Any, inv: Any, arity: int) -> Any:
    """Spacer's interpretation of ``Inv`` in the solution of the rules (its answer).

    The answer is ``ForAll(xs, Inv(xs) == body)``; the body is re-indexed so that variable
    ``i`` is ``Inv``'s ``i``-th argument, as :func:`to_expr` reads it. The level -1 cover is
    not the solution: with no initial state it is ``true``, which implies nothing, where the
    answer is ``false`` (tests/prove/regressions/no-initial-state-spacer-invariant.yaml).
    """
    answer = fp.get_answer()
    eq = answer.body() if z3.is_quantifier(answer) and answer.is_forall() else answer
    if not (z3.is_eq(eq) and z3.is_app(eq.arg(0)) and eq.arg(0).decl().eq(inv)):
        raise Untranslatable(f"Spacer's answer is not a definition of Inv: {str(answer)[:200]}")
    app, body = eq.arg(0), eq.arg(1)
    args = [app.arg(i) for i in range(arity)]
    if not all(z3.is_var(a) for a in args):
        raise Untranslatable("Spacer's answer applies Inv to terms, not variables")
    # variable index in the body -> Inv's argument position
    order = {z3.get_var_index(a): i for i, a in enumerate(args)}
    if len(order) != arity:
        raise Untranslatable("Spacer's answer repeats an argument of Inv")
    targets = [z3.Var(order[j], args[j_pos].sort()) for j, j_pos in sorted(order.items())]
    return z3.substitute_vars(body, *targets)
