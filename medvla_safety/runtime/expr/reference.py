"""The reference evaluator: exact arithmetic over the typed AST, and explanations.

This walker is the semantic yardstick the other backends are tested against. Reals are
exact rationals (a float state value is converted exactly), so it agrees with Z3. The gate
uses the faster :mod:`~medvla_safety.runtime.expr.compile` backend on the hot path and this one to
explain a rejection.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from medvla_safety.runtime.expr.nodes import (
    Abs,
    And,
    Arith,
    Cmp,
    Const,
    Def,
    Enabled,
    EnumLit,
    Expr,
    Implies,
    Ite,
    Lit,
    MinMax,
    Neg,
    Not,
    Or,
    Value,
    Var,
    walk,
)

__all__ = ["Failure", "conjuncts", "evaluate", "exact", "explain", "reads"]

Env = Mapping[str, object]


def exact(value: object) -> Value:
    """A state value as the language sees it: floats become exact rationals.

    Example:
        >>> exact(0.5)
        Fraction(1, 2)
    """
    if isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return Fraction(value)
    if isinstance(value, Fraction):
        return value
    raise TypeError(f"not a value of the language: {value!r}")


class _Eval:
    def __init__(self, env: Env, next_env: Env | None) -> None:
        self.env = env
        self.next_env = next_env

    def __call__(self, node: Expr) -> Value:
        handler = _HANDLERS.get(type(node))
        if handler is None:
            raise TypeError(f"cannot evaluate {type(node).__name__}; check the expression first")
        return handler(self, node)


def _var(ev: _Eval, node: Var) -> Value:
    env = ev.next_env if node.next else ev.env
    if env is None:
        raise KeyError(f"next({node.name}) needs the next state")
    return exact(env[node.name])


def _cmp(ev: _Eval, node: Cmp) -> Value:
    a, b = ev(node.left), ev(node.right)
    op = node.op
    if op == "==":
        return a == b
    if op == "!=":
        return a != b
    assert not isinstance(a, bool | str) and not isinstance(b, bool | str)
    if op == "<":
        return a < b
    if op == "<=":
        return a <= b
    if op == ">":
        return a > b
    return a >= b


def _arith(ev: _Eval, node: Arith) -> Value:
    a, b = ev(node.left), ev(node.right)
    assert not isinstance(a, bool | str) and not isinstance(b, bool | str)
    if node.op == "+":
        return a + b
    if node.op == "-":
        return a - b
    if node.op == "*":
        return a * b
    return Fraction(a) / Fraction(b)


def _num(v: Value) -> int | Fraction:
    assert not isinstance(v, bool | str)
    return v


def _abs(v: Value) -> Value:
    x = _num(v)
    return -x if x < 0 else x


_HANDLERS: dict[type, Callable[[_Eval, Any], Value]] = {
    Lit: lambda ev, n: n.value,
    EnumLit: lambda ev, n: n.value,
    Var: _var,
    Const: lambda ev, n: n.value,
    Def: lambda ev, n: ev(n.body),
    Enabled: lambda ev, n: ev(n.body),
    Not: lambda ev, n: not ev(n.arg),
    Neg: lambda ev, n: -_num(ev(n.arg)),
    And: lambda ev, n: all(ev(a) for a in n.args),
    Or: lambda ev, n: any(ev(a) for a in n.args),
    Implies: lambda ev, n: (not ev(n.left)) or bool(ev(n.right)),
    Cmp: _cmp,
    Arith: _arith,
    Abs: lambda ev, n: _abs(ev(n.arg)),
    MinMax: lambda ev, n: (min if n.op == "min" else max)(_num(ev(n.left)), _num(ev(n.right))),
    Ite: lambda ev, n: ev(n.then) if ev(n.cond) else ev(n.orelse),
}


def evaluate(expr: Expr, env: Env, next_env: Env | None = None) -> Value:
    """Evaluate a typed expression exactly.

    Args:
        expr: A typed expression.
        env: Values of the state variables (floats are read exactly).
        next_env: Values in the next state, for ``next(x)``.

    Example:
        >>> from medvla_safety.runtime.expr.check import Scope, VarInfo, check_text
        >>> from medvla_safety.runtime.expr.nodes import REAL
        >>> e = check_text("x + 0.1 <= 0.3", Scope(variables={"x": VarInfo("x", REAL)}))
        >>> evaluate(e, {"x": 0.2})   # exact: 0.2 (as a float) + 1/10 is a hair above 0.3
        False
    """
    return _Eval(env, next_env)(expr)


@dataclass(frozen=True)
class Failure:
    """One reason a condition is false: the innermost false clause and the values it read.

    Attributes:
        path: The named definitions the clause sits in, outermost first.
        node: The false clause.
        values: The state variables it reads, with their values.
    """

    path: tuple[str, ...]
    node: Expr
    values: Mapping[str, object]


def conjuncts(expr: Expr, path: tuple[str, ...] = ()) -> list[tuple[Expr, tuple[str, ...]]]:
    """The conditions ``expr`` is the conjunction of, with the definitions they sit in.

    ``and``, definitions and ``enabled(F)`` are opened.

    Example:
        >>> from medvla_safety.runtime.expr.parse import parse
        >>> [type(n).__name__ for n, _ in conjuncts(parse("a and (b and c)"))]
        ['Name', 'Name', 'Name']
    """
    if isinstance(expr, And):
        return [leaf for arg in expr.args for leaf in conjuncts(arg, path)]
    if isinstance(expr, Def):
        return conjuncts(expr.body, (*path, expr.name))
    if isinstance(expr, Enabled):
        return conjuncts(expr.body, (*path, f"enabled({expr.function})"))
    return [(expr, path)]


def reads(expr: Expr) -> tuple[str, ...]:
    """The current-state variables ``expr`` reads, sorted."""
    return tuple(sorted({n.name for n in walk(expr) if isinstance(n, Var) and not n.next}))


def explain(expr: Expr, env: Env, path: tuple[str, ...] = ()) -> list[Failure]:
    """The innermost false clauses of a false condition (empty when it holds).

    Conjunctions, definitions and ``enabled(F)`` are opened; any other false node is reported
    whole.

    Example:
        >>> from medvla_safety.runtime.expr.check import Scope, VarInfo, check_text
        >>> from medvla_safety.runtime.expr.nodes import BOOL
        >>> scope = Scope(variables={"a": VarInfo("a", BOOL), "b": VarInfo("b", BOOL)})
        >>> [f.values for f in explain(check_text("a and b", scope), {"a": True, "b": False})]
        [{'b': False}]
    """
    return [
        Failure(p, node, {n: env[n] for n in reads(node) if n in env})
        for node, p in conjuncts(expr, path)
        if not evaluate(node, env)
    ]
