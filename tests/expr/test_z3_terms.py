"""The fast Boolean builders build exactly the terms the z3 API builds."""

from __future__ import annotations

from medvla_safety._z3 import z3
from medvla_safety.runtime.expr import z3_terms


def test_the_same_terms_as_the_z3_api() -> None:
    ctx = z3.Context()
    p, q, r = (z3.Bool(n, ctx) for n in "pqr")
    x = z3.Real("x", ctx)
    atoms = [p, q, x <= 1, z3.Not(r)]
    assert z3_terms.conj(atoms, ctx).eq(z3.And(*atoms))
    assert z3_terms.disj(atoms, ctx).eq(z3.Or(*atoms))
    assert z3_terms.conj([p], ctx).eq(z3.And(p))
    assert z3_terms.conj([], ctx).eq(z3.BoolVal(True, ctx))
    assert z3_terms.disj([], ctx).eq(z3.BoolVal(False, ctx))
    assert z3_terms.implies(p, x > 2).eq(z3.Implies(p, x > 2))
    assert z3_terms.negate(q).eq(z3.Not(q))
    # a Python bool is coerced as the z3 API does
    assert z3_terms.conj([p, True], ctx).eq(z3.And(p, True))
    assert z3_terms.implies(p, False).eq(z3.Implies(p, False))


def test_add_and_check_match_the_solver_api() -> None:
    ctx = z3.Context()
    p, q = z3.Bool("p", ctx), z3.Bool("q", ctx)
    x = z3.Int("x", ctx)
    s = z3.Solver(ctx=ctx)
    z3_terms.add(s, z3.Implies(p, x > 3))
    z3_terms.add(s, z3.Implies(q, x < 2))
    added = list(s.assertions())
    assert len(added) == 2
    assert added[0].eq(z3.Implies(p, x > 3)) and added[1].eq(z3.Implies(q, x < 2))
    assert z3_terms.check(s, [p]) == z3.sat
    assert z3_terms.check(s, [p, q]) == z3.unsat
    assert {str(c) for c in s.unsat_core()} == {"p", "q"}
    assert z3_terms.check(s, []) == s.check()
