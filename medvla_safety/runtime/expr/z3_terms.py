"""Boolean Z3 terms and solver checks without the Python API's per-argument coercions.

``z3.And(a, b)`` casts each argument to a Boolean (asking Z3 for its sort, comparing sorts,
wrapping the answer), then calls ``Z3_mk_and``. When every argument already is a Boolean
term of the one context, that work changes nothing: these helpers call the same C function
on the same arguments, so they build the same term (Z3 shares equal terms) with a fraction
of the calls. Anything else (a Python ``bool``, a probe, terms of another context) goes
through the ordinary API, so the result is always the term ``z3`` would build.

The prover builds many such terms per proof (``medvla_safety.analysis.prove``), and mutation
analysis
builds them again for every mutant.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from medvla_safety._z3 import z3

__all__ = ["add", "check", "conj", "disj", "implies", "negate"]

_core: Any = z3.z3core
_Bool: Any = z3.BoolRef
_Ast: Any = z3.Ast


def _plain(args: Sequence[Any], ctx: Any) -> bool:
    """True when every argument is a Boolean term of ``ctx`` (no coercion can change it)."""
    return all(type(a) is _Bool and a.ctx is ctx for a in args)


def conj(args: Sequence[Any], ctx: Any) -> Any:
    """``z3.And(*args)`` (true when empty) in context ``ctx``."""
    return _nary(_core.Z3_mk_and, z3.And, True, args, ctx)


def disj(args: Sequence[Any], ctx: Any) -> Any:
    """``z3.Or(*args)`` (false when empty) in context ``ctx``."""
    return _nary(_core.Z3_mk_or, z3.Or, False, args, ctx)


def _nary(mk: Any, api: Any, empty: bool, args: Sequence[Any], ctx: Any) -> Any:
    if not args:
        return z3.BoolVal(empty, ctx)
    if not _plain(args, ctx):
        return api(*args)
    arr = (_Ast * len(args))(*[a.as_ast() for a in args])
    return _Bool(mk(ctx.ref(), len(args), arr), ctx)


def implies(a: Any, b: Any) -> Any:
    """``z3.Implies(a, b)``."""
    ctx = getattr(a, "ctx", None)
    if ctx is None or not _plain((a, b), ctx):
        return z3.Implies(a, b)
    return _Bool(_core.Z3_mk_implies(ctx.ref(), a.as_ast(), b.as_ast()), ctx)


def negate(a: Any) -> Any:
    """``z3.Not(a)``."""
    ctx = getattr(a, "ctx", None)
    if ctx is None or type(a) is not _Bool:
        return z3.Not(a)
    return _Bool(_core.Z3_mk_not(ctx.ref(), a.as_ast()), ctx)


def add(solver: Any, term: Any) -> None:
    """``solver.add(term)``."""
    ctx = solver.ctx
    if type(term) is not _Bool or term.ctx is not ctx:
        solver.add(term)
        return
    _core.Z3_solver_assert(ctx.ref(), solver.solver, term.as_ast())


def check(solver: Any, assumptions: Sequence[Any]) -> Any:
    """``solver.check(*assumptions)``."""
    ctx = solver.ctx
    if not _plain(assumptions, ctx):
        return solver.check(*assumptions)
    arr = (_Ast * len(assumptions))(*[a.as_ast() for a in assumptions])
    r = _core.Z3_solver_check_assumptions(ctx.ref(), solver.solver, len(assumptions), arr)
    return z3.CheckSatResult(r)
