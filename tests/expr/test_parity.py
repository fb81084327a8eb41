"""Property-based parity of the backends over random typed expressions and states."""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from medvla_safety.runtime.expr.compile import compile_allowed
from medvla_safety.runtime.expr.nodes import (
    BOOL,
    INT,
    REAL,
    Abs,
    And,
    Arith,
    Cmp,
    Const,
    EnumLit,
    Implies,
    Ite,
    Lit,
    MinMax,
    Neg,
    Not,
    Or,
    Var,
)
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.expr.text import to_text
from tests.expr.examples import PHASE, SCOPE
from tests.expr.test_backends import compiled_value, typed, z3_value

CONSTS = [Fraction(7, 20), Fraction(10), Fraction(5, 2), Fraction(1, 3), Fraction(-3, 8)]

decimals = st.sampled_from(CONSTS) | st.integers(-20, 20).map(lambda n: Fraction(n, 4))


def reals(depth: int) -> st.SearchStrategy[Any]:
    leaf = st.one_of(
        st.sampled_from(["x", "y"]).map(lambda n: Var(n, type=REAL)),
        decimals.map(lambda q: Lit(q, type=REAL)),
        st.sampled_from(["lo", "tol", "margin"]).map(
            lambda n: Const(n, SCOPE.constants[n].value, type=REAL)
        ),
    )
    if depth <= 0:
        return leaf
    sub = reals(depth - 1)
    anynum = st.one_of(sub, ints(depth - 1))
    return st.one_of(
        leaf,
        sub.map(lambda a: Neg(a, type=REAL)),
        sub.map(lambda a: Abs(a, type=REAL)),
        st.tuples(st.sampled_from(["min", "max"]), sub, anynum).map(
            lambda t: MinMax(t[0], t[1], t[2], type=REAL)
        ),
        st.tuples(st.sampled_from(["+", "-"]), sub, anynum).map(
            lambda t: Arith(t[0], t[1], t[2], type=REAL)
        ),
        st.tuples(sub, decimals).map(lambda t: Arith("*", t[0], Lit(t[1], type=REAL), type=REAL)),
        st.tuples(sub, decimals.filter(lambda q: q != 0)).map(
            lambda t: Arith("/", t[0], Lit(t[1], type=REAL), type=REAL)
        ),
        st.tuples(bools(depth - 1), sub, sub).map(lambda t: Ite(t[0], t[1], t[2], type=REAL)),
    )


def ints(depth: int) -> st.SearchStrategy[Any]:
    leaf = st.one_of(
        st.just(Var("n", type=INT)),
        st.integers(-5, 15).map(lambda v: Lit(v, type=INT)),
        st.just(Const("k", 3, type=INT)),
    )
    if depth <= 0:
        return leaf
    sub = ints(depth - 1)
    return st.one_of(
        leaf,
        st.tuples(st.sampled_from(["+", "-"]), sub, sub).map(
            lambda t: Arith(t[0], t[1], t[2], type=INT)
        ),
        st.tuples(sub, st.integers(-3, 3)).map(
            lambda t: Arith("*", t[0], Lit(t[1], type=INT), type=INT)
        ),
        sub.map(lambda a: Abs(a, type=INT)),
        st.tuples(bools(depth - 1), sub, sub).map(lambda t: Ite(t[0], t[1], t[2], type=INT)),
    )


def bools(depth: int) -> st.SearchStrategy[Any]:
    leaf = st.one_of(
        st.sampled_from(["ok", "flag"]).map(lambda n: Var(n, type=BOOL)),
        st.booleans().map(lambda b: Lit(b, type=BOOL)),
        st.sampled_from(PHASE.members).map(
            lambda m: Cmp("==", Var("phase", type=PHASE), EnumLit(m, type=PHASE), type=BOOL)
        ),
    )
    if depth <= 0:
        return leaf
    sub = bools(depth - 1)
    num = st.one_of(reals(depth - 1), ints(depth - 1))
    return st.one_of(
        leaf,
        sub.map(lambda a: Not(a, type=BOOL)),
        st.lists(sub, min_size=2, max_size=3).map(lambda xs: And(tuple(xs), type=BOOL)),
        st.lists(sub, min_size=2, max_size=3).map(lambda xs: Or(tuple(xs), type=BOOL)),
        st.tuples(sub, sub).map(lambda t: Implies(t[0], t[1], type=BOOL)),
        st.tuples(st.sampled_from(["==", "!=", "<", "<=", ">", ">="]), num, num).map(
            lambda t: Cmp(t[0], t[1], t[2], type=BOOL)
        ),
        st.tuples(sub, sub, sub).map(lambda t: Ite(t[0], t[1], t[2], type=BOOL)),
    )


def near(q: Fraction) -> st.SearchStrategy[float]:
    f = float(q)
    return st.sampled_from([f, math.nextafter(f, math.inf), math.nextafter(f, -math.inf), -f])


floats = st.one_of(
    st.floats(-10, 10, allow_nan=False),
    *[near(q) for q in CONSTS],
    st.integers(-40, 40).map(lambda n: n / 4),
)

states = st.fixed_dictionaries(
    {
        "x": floats,
        "y": floats,
        "n": st.integers(0, 12),
        "ok": st.booleans(),
        "flag": st.booleans(),
        "phase": st.sampled_from(PHASE.members),
    }
)


@settings(max_examples=300)
@given(expr=bools(3), env=states)
def test_boolean_backends_agree(expr: Any, env: dict[str, object]) -> None:
    ref = evaluate(expr, env)
    assert compiled_value(expr, env) == ref
    assert z3_value(expr, env) == ref
    assert evaluate(typed(to_text(expr)), env) == ref


@settings(max_examples=200)
@given(expr=reals(3), env=states)
def test_real_backends_agree(expr: Any, env: dict[str, object]) -> None:
    ref = evaluate(expr, env)
    assert z3_value(expr, env) == ref
    assert evaluate(typed(to_text(expr)), env) == ref
    got = compiled_value(expr, env)
    assert float(got) == float(ref)  # type: ignore[arg-type]


@settings(max_examples=150)
@given(expr=ints(3), env=states)
def test_int_backends_agree(expr: Any, env: dict[str, object]) -> None:
    ref = evaluate(expr, env)
    assert compiled_value(expr, env) == ref
    assert z3_value(expr, env) == ref
    assert evaluate(typed(to_text(expr)), env) == ref


@settings(max_examples=150)
@given(exprs=st.lists(bools(2), min_size=1, max_size=5), env=states)
def test_the_allowed_set_is_the_set_of_predicates_that_hold(
    exprs: list[Any], env: dict[str, object]
) -> None:
    """``compile_allowed`` (F(s) in one call) names exactly the predicates the reference holds."""
    named = {f"F{i}": e for i, e in enumerate(exprs)}
    expected = frozenset(n for n, e in named.items() if evaluate(e, env))
    assert compile_allowed(named)(env) == expected
