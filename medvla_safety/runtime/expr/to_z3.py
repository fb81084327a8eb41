"""The proof backend: typed expressions to Z3 terms.

Imported only by the prover; the runtime gate never loads Z3.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from fractions import Fraction
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.runtime.expr import z3_terms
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
    Kind,
    Lit,
    MinMax,
    Neg,
    Not,
    Or,
    Type,
    Var,
)

__all__ = ["EnumSorts", "fresh_sort_name", "literal", "to_z3"]

_sort_ids = itertools.count()


def fresh_sort_name(base: str) -> str:
    """A sort name not used before in this process (Z3 sort names are global)."""
    return f"{base}!{next(_sort_ids)}"


VarLookup = Callable[[str, bool], Any]


class EnumSorts:
    """One Z3 enumeration sort per enum type, created once per context.

    Args:
        ctx: The Z3 context terms live in (None: Z3's global context).
    """

    def __init__(self, ctx: Any = None) -> None:
        self.ctx = ctx
        self._sorts: dict[tuple[str, tuple[str, ...]], tuple[Any, dict[str, Any]]] = {}
        # numerals made once: Z3 shares equal terms anyway, and a rational costs a simplify
        self.literals: dict[tuple[Kind, object], Any] = {}

    def sort(self, t: Type) -> Any:
        """The Z3 sort of enum type ``t``."""
        return self._get(t)[0]

    def member(self, t: Type, name: str) -> Any:
        """The Z3 constant for member ``name`` of ``t``."""
        return self._get(t)[1][name]

    def _get(self, t: Type) -> tuple[Any, dict[str, Any]]:
        key = (t.name, t.members)
        if key not in self._sorts:
            sort, consts = z3.EnumSort(
                t.name if self.ctx is not None else fresh_sort_name(t.name),
                list(t.members),
                ctx=self.ctx,
            )
            self._sorts[key] = (sort, dict(zip(t.members, consts, strict=True)))
        return self._sorts[key]


def literal(value: object, t: Type, enums: EnumSorts) -> Any:
    """A Z3 literal of type ``t``."""
    if t.kind is Kind.INT or t.kind is Kind.REAL:
        # checked before the cache: a float equal to a cached rational must not pass
        if t.kind is Kind.INT:
            assert isinstance(value, int)
        else:
            assert isinstance(value, int | Fraction) and not isinstance(value, bool)
        key = (t.kind, value)
        made = enums.literals.get(key)
        if made is None:
            made = enums.literals[key] = _literal(value, t, enums)
        return made
    return _literal(value, t, enums)


def _literal(value: object, t: Type, enums: EnumSorts) -> Any:
    if t.kind is Kind.BOOL:
        return z3.BoolVal(bool(value), enums.ctx)
    if t.kind is Kind.INT:
        assert isinstance(value, int)
        return z3.IntVal(value, enums.ctx)
    if t.kind is Kind.REAL:
        assert isinstance(value, int | Fraction) and not isinstance(value, bool)
        q = Fraction(value)
        return z3.Q(q.numerator, q.denominator, enums.ctx)
    assert isinstance(value, str)
    return enums.member(t, value)


def _real(x: Any) -> Any:
    return z3.ToReal(x) if z3.is_int(x) else x


class _ToZ3:
    def __init__(self, lookup: VarLookup, enums: EnumSorts, memo: dict[int, Any] | None) -> None:
        self.lookup = lookup
        self.enums = enums
        # definition bodies shared by many guards, by identity: (body, term)
        self.memo = memo

    def __call__(self, n: Expr) -> Any:
        if isinstance(n, Lit | Const):
            assert n.type is not None
            return literal(n.value, n.type, self.enums)
        if isinstance(n, EnumLit):
            assert n.type is not None
            return self.enums.member(n.type, n.value)
        if isinstance(n, Var):
            return self.lookup(n.name, n.next)
        if isinstance(n, Def | Enabled):
            if self.memo is None:
                return self(n.body)
            hit = self.memo.get(id(n.body))
            if hit is None or hit[0] is not n.body:
                hit = self.memo[id(n.body)] = (n.body, self(n.body))
            return hit[1]
        if isinstance(n, Not):
            return z3_terms.negate(self(n.arg))
        if isinstance(n, Neg):
            return -self(n.arg)
        if isinstance(n, And):
            return z3_terms.conj([self(a) for a in n.args], self.enums.ctx)
        if isinstance(n, Or):
            return z3_terms.disj([self(a) for a in n.args], self.enums.ctx)
        if isinstance(n, Implies):
            return z3_terms.implies(self(n.left), self(n.right))
        if isinstance(n, Cmp):
            a, b = self(n.left), self(n.right)
            numeric = n.left.type is not None and n.left.type.numeric
            if numeric and z3.is_int(a) != z3.is_int(b):
                a, b = _real(a), _real(b)
            return {
                "==": lambda: a == b,
                "!=": lambda: a != b,
                "<": lambda: a < b,
                "<=": lambda: a <= b,
                ">": lambda: a > b,
                ">=": lambda: a >= b,
            }[n.op]()
        if isinstance(n, Arith):
            a, b = self(n.left), self(n.right)
            if n.op == "/":
                return _real(a) / _real(b)
            if z3.is_int(a) != z3.is_int(b):
                a, b = _real(a), _real(b)
            if n.op == "+":
                return a + b
            if n.op == "-":
                return a - b
            return a * b
        if isinstance(n, Abs):
            x = self(n.arg)
            return z3.If(x >= 0, x, -x)
        if isinstance(n, MinMax):
            a, b = self(n.left), self(n.right)
            if z3.is_int(a) != z3.is_int(b):
                a, b = _real(a), _real(b)
            return z3.If(a <= b, a, b) if n.op == "min" else z3.If(a >= b, a, b)
        if isinstance(n, Ite):
            c, a, b = self(n.cond), self(n.then), self(n.orelse)
            if n.type is not None and n.type.numeric and z3.is_int(a) != z3.is_int(b):
                a, b = _real(a), _real(b)
            return z3.If(c, a, b)
        raise TypeError(f"no Z3 translation for {type(n).__name__}")


def to_z3(
    expr: Expr,
    lookup: VarLookup | Mapping[str, Any],
    enums: EnumSorts,
    memo: dict[int, Any] | None = None,
) -> Any:
    """Translate a typed expression into a Z3 term.

    Args:
        expr: A typed expression.
        lookup: ``lookup(name, is_next)`` gives the Z3 term of a state variable (a mapping
            from names works for expressions without ``next``).
        enums: The enum sorts of this encoding.
        memo: Terms of definition bodies already translated over the same ``lookup``
            (filled in; None: none kept).
    """
    if isinstance(lookup, Mapping):
        table = lookup

        def lookup(name: str, is_next: bool) -> Any:
            if is_next:
                raise KeyError(f"next({name}) has no term here")
            return table[name]

    return _ToZ3(lookup, enums, memo)(expr)
