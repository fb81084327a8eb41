"""The runtime backend: typed expressions compiled to plain Python functions.

The gate evaluates guards through these functions, so it needs no solver at run time. The
generated code is exact, matching the reference evaluator and Z3:

* a comparison of a rounding-free side (variables, ``abs``, ``min``/``max``, ``if``, negation,
  integer arithmetic) with a constant is compiled to a float comparison against the constant
  rounded *in the direction that keeps the comparison exact* (``x <= 0.35`` becomes
  ``x <= 0.34999999999999997``, the largest float not above 7/20), so it agrees with the
  rational semantics for every float ``x``; an ``int`` given for a real variable (Python ints
  are exact at any size) is compared with the integer bound instead (``floor``/``ceil``), since
  the rounded float bound is exact for floats only (``2**54 + 1`` lies between it and k);
* any other comparison that involves real arithmetic is evaluated in exact rationals.

Constants are folded at compile time. The generated source is kept on the function
(``fn.source``) for inspection and audit.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping
from fractions import Fraction
from typing import Any, Final, cast

from medvla_safety.runtime.expr.check import is_constant
from medvla_safety.runtime.expr.nodes import (
    INT,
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
    Var,
)
from medvla_safety.runtime.expr.reference import evaluate

__all__ = [
    "CompiledPredicate",
    "CompiledValue",
    "compile_allowed",
    "compile_predicate",
    "compile_value",
    "define_function",
    "float_above",
    "float_below",
]

CompiledPredicate = Callable[[Mapping[str, Any]], bool]
CompiledValue = Callable[[Mapping[str, Any]], Any]

_FLIP: Final = {"<": ">", "<=": ">=", ">": "<", ">=": "<=", "==": "==", "!=": "!="}


_MAX_FLOAT: Final = Fraction(sys.float_info.max)


def float_below(q: Fraction) -> float:
    """The largest float <= q (``-inf`` below the most negative float)."""
    if q > _MAX_FLOAT:
        return sys.float_info.max
    if q < -_MAX_FLOAT:
        return -math.inf
    f = float(q)
    return f if Fraction(f) <= q else math.nextafter(f, -math.inf)


def float_above(q: Fraction) -> float:
    """The smallest float >= q (``inf`` above the largest float)."""
    if q < -_MAX_FLOAT:
        return -sys.float_info.max
    if q > _MAX_FLOAT:
        return math.inf
    f = float(q)
    return f if Fraction(f) >= q else math.nextafter(f, math.inf)


def _is_float(q: int | Fraction) -> bool:
    """True when some float equals ``q`` exactly."""
    return -_MAX_FLOAT <= q <= _MAX_FLOAT and Fraction(float(q)) == q


class _Codegen:
    def __init__(self, prefix: str = "_k") -> None:
        self.consts: dict[str, object] = {"_F": Fraction}
        self.counter = 0
        self.prefix = prefix  # of the constants' names: code from two generators can share a body

    def bind(self, value: object) -> str:
        name = f"{self.prefix}{self.counter}"
        self.counter += 1
        self.consts[name] = value
        return name

    # ---- boolean context -------------------------------------------------------------
    def pred(self, n: Expr) -> str:
        if isinstance(n, Lit):
            return "True" if n.value else "False"
        if isinstance(n, Var):
            return f"s[{n.name!r}]"
        if isinstance(n, Const):
            return "True" if n.value else "False"
        if isinstance(n, (Def, Enabled)):
            return self.pred(n.body)
        if isinstance(n, Not):
            return f"(not {self.pred(n.arg)})"
        if isinstance(n, And):
            return "(" + " and ".join(self.pred(a) for a in n.args) + ")"
        if isinstance(n, Or):
            return "(" + " or ".join(self.pred(a) for a in n.args) + ")"
        if isinstance(n, Implies):
            return f"((not {self.pred(n.left)}) or {self.pred(n.right)})"
        if isinstance(n, Ite):
            return f"({self.pred(n.then)} if {self.pred(n.cond)} else {self.pred(n.orelse)})"
        if isinstance(n, Cmp):
            return self.cmp(n)
        raise TypeError(f"{type(n).__name__} is not a condition")

    def cmp(self, n: Cmp) -> str:
        assert n.left.type is not None
        if not n.left.type.numeric:
            # bool or enum equality
            if n.left.type.kind is Kind.BOOL:
                return f"({self.pred(n.left)} {n.op} {self.pred(n.right)})"
            return f"({self.value_exact(n.left)} {n.op} {self.value_exact(n.right)})"
        lconst, rconst = is_constant(n.left), is_constant(n.right)
        if lconst and rconst:
            return "True" if evaluate(n, {}) else "False"
        if rconst or lconst:
            side, const, op = (n.left, n.right, n.op) if rconst else (n.right, n.left, _FLIP[n.op])
            k = evaluate(const, {})
            assert isinstance(k, int | Fraction) and not isinstance(k, bool)
            code = self.rounding_free(side)
            if code is not None:
                return self.against_constant(code, side.type == INT, op, Fraction(k))
        left, right = self.rounding_free(n.left), self.rounding_free(n.right)
        if left is not None and right is not None:
            return f"({left} {n.op} {right})"
        return f"({self.frac(n.left)} {n.op} {self.frac(n.right)})"

    def against_constant(self, code: str, is_int: bool, op: str, k: Fraction) -> str:
        if is_int:
            # integer side: compare with the integer bound, exactly
            if op in ("==", "!="):
                if k.denominator != 1:
                    return "False" if op == "==" else "True"
                return f"({code} {op} {k.numerator})"
            if op in ("<=", ">"):
                return f"({code} {op} {math.floor(k)})"
            return f"({code} {op} {math.ceil(k)})"
        if _is_float(k):
            # Python compares an int with a float exactly, so this holds for ints too
            return f"({code} {op} {float(k)!r})"
        # A real side is a float or, when the state gives a real variable as an int, an int:
        # the rounded float bound is exact only for floats (an int such as 2**54 + 1 may lie
        # between it and k), so ints are compared against the integer bound instead.
        v = f"_v{self.counter}"
        self.counter += 1
        as_float = self.against_float(v, op, k)
        as_int = self.against_constant(v, True, op, k)
        return f"({as_float} if type({v} := {code}) is float else {as_int})"

    @staticmethod
    def against_float(code: str, op: str, k: Fraction) -> str:
        """``code op k`` for a float ``code`` and a ``k`` that no float equals."""
        if op == "==":
            return "False"
        if op == "!=":
            return "True"
        if op in ("<=", "<"):
            return f"({code} <= {float_below(k)!r})"
        return f"({code} >= {float_above(k)!r})"

    # ---- numeric context -------------------------------------------------------------
    def rounding_free(self, n: Expr) -> str | None:
        """Float/int code for ``n`` if computing it cannot round, else None."""
        if isinstance(n, Var):
            return f"s[{n.name!r}]"
        if isinstance(n, (Lit, Const)):
            v = n.value
            assert not isinstance(v, bool)
            if isinstance(v, int):
                return repr(v)
            if _is_float(v):
                return repr(float(v))
            return None
        if isinstance(n, Def):
            return self.rounding_free(n.body)
        if isinstance(n, Neg):
            inner = self.rounding_free(n.arg)
            return None if inner is None else f"(-{inner})"
        if isinstance(n, Abs):
            inner = self.rounding_free(n.arg)
            return None if inner is None else f"abs({inner})"
        if isinstance(n, MinMax):
            a, b = self.rounding_free(n.left), self.rounding_free(n.right)
            return None if a is None or b is None else f"{n.op}({a}, {b})"
        if isinstance(n, Ite):
            a, b = self.rounding_free(n.then), self.rounding_free(n.orelse)
            if a is None or b is None:
                return None
            return f"({a} if {self.pred(n.cond)} else {b})"
        if isinstance(n, Arith) and n.type == INT:
            a, b = self.rounding_free(n.left), self.rounding_free(n.right)
            if a is None or b is None:
                return None
            return f"({a} {n.op} {b})"
        return None

    def frac(self, n: Expr) -> str:
        """Exact code: real variables are lifted to Fractions."""
        if isinstance(n, Var):
            return f"_F(s[{n.name!r}])" if n.type and n.type.kind is Kind.REAL else f"s[{n.name!r}]"
        if isinstance(n, (Lit, Const)):
            v = n.value
            return repr(v) if isinstance(v, int) else self.bind(Fraction(v))
        if isinstance(n, Def):
            return self.frac(n.body)
        if isinstance(n, Neg):
            return f"(-{self.frac(n.arg)})"
        if isinstance(n, Abs):
            return f"abs({self.frac(n.arg)})"
        if isinstance(n, MinMax):
            return f"{n.op}({self.frac(n.left)}, {self.frac(n.right)})"
        if isinstance(n, Ite):
            return f"({self.frac(n.then)} if {self.pred(n.cond)} else {self.frac(n.orelse)})"
        if isinstance(n, Arith):
            if n.op == "/":
                return f"(_F({self.frac(n.left)}) / {self.frac(n.right)})"
            return f"({self.frac(n.left)} {n.op} {self.frac(n.right)})"
        raise TypeError(f"{type(n).__name__} is not a number")

    def value_exact(self, n: Expr) -> str:
        """Code for a value of any type, exact (used for enums, effects)."""
        assert n.type is not None
        if n.type.kind is Kind.BOOL:
            return self.pred(n)
        if n.type.kind is Kind.ENUM:
            if isinstance(n, EnumLit):
                return repr(n.value)
            if isinstance(n, Var):
                return f"s[{n.name!r}]"
            if isinstance(n, Def):
                return self.value_exact(n.body)
            if isinstance(n, Ite):
                return (
                    f"({self.value_exact(n.then)} if {self.pred(n.cond)} "
                    f"else {self.value_exact(n.orelse)})"
                )
            raise TypeError(f"{type(n).__name__} is not an enum value")
        return self.frac(n)


def define_function(
    name: str, source: str, namespace: Mapping[str, object], *, label: str | None = None
) -> Any:
    r"""The function ``name`` that the generated ``source`` defines, run in a copy of ``namespace``.

    The one place the kernel turns generated Python into a function (compiled guards, the
    gate's fast paths, the audit encoder, the fuzz sampler). Every name a generator puts in
    ``source`` is its own identifier or a ``repr`` literal; values travel in ``namespace``.
    The function keeps its text as ``fn.source``; tracebacks name ``<medvla-safety:LABEL>``.

    Example:
        >>> twice = define_function("twice", "def twice(x):\n    return _k * x\n", {"_k": 2})
        >>> twice(3), twice.source.splitlines()[0]
        (6, 'def twice(x):')
    """
    scope = dict(namespace)
    exec(compile(source, f"<medvla-safety:{label or name}>", "exec"), scope)
    fn: Any = scope[name]
    fn.source = source
    return fn


def _build(body: str, cg: _Codegen, name: str) -> Callable[[Mapping[str, Any]], Any]:
    source = f"def {name}(s):\n    return {body}\n"
    return cast(Callable[[Mapping[str, Any]], Any], define_function(name, source, cg.consts))


def compile_predicate(expr: Expr, name: str = "guard") -> CompiledPredicate:
    """Compile a typed boolean expression into ``f(state) -> bool``.

    The state is a mapping from variable names to validated values (``bool``, ``int``,
    ``float``, enum member ``str``).

    Example:
        >>> from medvla_safety.runtime.expr.check import Scope, VarInfo, check_text
        >>> from medvla_safety.runtime.expr.nodes import REAL
        >>> scope = Scope(variables={"x": VarInfo("x", REAL)})
        >>> f = compile_predicate(check_text("x <= 0.35", scope))
        >>> f({"x": 0.35})   # the float 0.35 is just below 7/20
        True
    """
    cg = _Codegen()
    return _build(cg.pred(expr), cg, _identifier(name))


def compile_allowed(guards: Mapping[str, Expr]) -> Callable[[Mapping[str, Any]], frozenset[str]]:
    """Compile named predicates into one ``f(state) -> frozenset`` of the names that hold.

    Each predicate is the code :func:`compile_predicate` generates for it, so the set is
    ``frozenset(n for n, e in guards.items() if compile_predicate(e)(state))``, in one call.

    Example:
        >>> from medvla_safety.runtime.expr.check import Scope, VarInfo, check_text
        >>> from medvla_safety.runtime.expr.nodes import REAL
        >>> scope = Scope(variables={"x": VarInfo("x", REAL)})
        >>> f = compile_allowed({"LOW": check_text("x <= 0.35", scope),
        ...                      "HIGH": check_text("x > 0.35", scope)})
        >>> sorted(f({"x": 0.35})), sorted(f({"x": 0.36}))
        (['LOW'], ['HIGH'])
    """
    cg = _Codegen()
    lines = ["def allowed(s):", "    out = []"]
    for name, expr in guards.items():
        lines.append(f"    if {cg.pred(expr)}: out.append({cg.bind(name)})")
    cg.consts["_frozenset"] = frozenset
    lines.append("    return _frozenset(out)")
    fn = define_function("allowed", "\n".join(lines) + "\n", cg.consts, label="allowed")
    return cast(Callable[[Mapping[str, Any]], frozenset[str]], fn)


def compile_value(expr: Expr, name: str = "value") -> CompiledValue:
    """Compile a typed expression of any type into ``f(state) -> value``.

    Reals come back as the float nearest the exact result, ints as ``int``, enum members as
    ``str``.
    """
    cg = _Codegen()
    body = cg.value_exact(expr)
    if expr.type is not None and expr.type.kind is Kind.REAL:
        body = f"float({body})"
    elif expr.type is not None and expr.type.kind is Kind.INT:
        body = f"int({body})"
    return _build(body, cg, _identifier(name))


def _identifier(name: str) -> str:
    cleaned = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in name)
    if not cleaned or cleaned[0].isdigit():
        cleaned = "_" + cleaned
    return cleaned
