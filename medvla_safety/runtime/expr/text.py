"""Readable text for reports and reasons: the third walker over the typed AST.

The output parses back to an expression with the same meaning (a property test checks it).
"""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction
from typing import Any

from medvla_safety.runtime.expr.nodes import (
    Abs,
    And,
    Arith,
    Call,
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
    Name,
    Neg,
    Not,
    Or,
    Var,
)

__all__ = ["format_value", "show_value", "to_text"]

# Binding strength; higher binds tighter.
_IMPLIES, _OR, _AND, _NOT, _CMP, _SUM, _PROD, _UNARY, _ATOM = range(1, 10)


def format_value(value: object) -> str:
    """A value as the language writes it (exact decimals where the rational has one).

    Example:
        >>> format_value(Fraction(7, 20)), format_value(True), format_value(Fraction(1, 3))
        ('0.35', 'true', '(1 / 3)')
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        value = Fraction(value)
    if isinstance(value, Fraction):
        if value.denominator == 1:
            return str(value.numerator)
        den = value.denominator
        twos = fives = 0
        while den % 2 == 0:
            den //= 2
            twos += 1
        while den % 5 == 0:
            den //= 5
            fives += 1
        if den == 1:
            digits = max(twos, fives)
            scaled = abs(value.numerator) * (10**digits) // value.denominator
            sign = "-" if value < 0 else ""
            whole, frac = divmod(scaled, 10**digits)
            return f"{sign}{whole}.{str(frac).rjust(digits, '0')}"
        return f"({value.numerator} / {value.denominator})"
    if isinstance(value, str):
        return repr(value)
    return str(value)


def show_value(value: object) -> str:
    """A state value for people.

    Floats as Python writes them, enum members bare, the rest in the language's notation.

    Example:
        >>> show_value(0.9), show_value("aligning"), show_value(Fraction(1, 2))
        ('0.9', 'aligning', '0.5')
    """
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return value
    return format_value(value)


class _Text:
    def __init__(self, expand: bool, constants_as_values: bool) -> None:
        self.expand = expand
        self.constants_as_values = constants_as_values

    def __call__(self, node: Expr, outer: int = 0) -> str:
        handler = _HANDLERS.get(type(node))
        if handler is None:
            raise TypeError(f"no text for {type(node).__name__}")
        text, level = handler(self, node)
        return f"({text})" if level < outer else text


def _lit(t: _Text, n: Lit) -> tuple[str, int]:
    text = format_value(n.value)
    negative = not isinstance(n.value, bool) and n.value < 0
    return text, (_UNARY if negative else _ATOM)


def _nary(word: str, level: int) -> Callable[[_Text, Any], tuple[str, int]]:
    return lambda t, n: (f" {word} ".join(t(a, level + 1) for a in n.args), level)


def _binary(t: _Text, n: Cmp | Arith) -> tuple[str, int]:
    if isinstance(n, Cmp):
        level = _CMP
        return f"{t(n.left, level + 1)} {n.op} {t(n.right, level + 1)}", level
    level = _SUM if n.op in "+-" else _PROD
    return f"{t(n.left, level)} {n.op} {t(n.right, level + 1)}", level


def _def(t: _Text, n: Def | Enabled) -> tuple[str, int]:
    if t.expand:
        return t(n.body), _IMPLIES
    return (n.name if isinstance(n, Def) else f"enabled({n.function})"), _ATOM


def _const(t: _Text, n: Const) -> tuple[str, int]:
    if t.constants_as_values:
        return _lit(t, Lit(n.value))
    return n.name, _ATOM


_HANDLERS: dict[type, Callable[[_Text, Any], tuple[str, int]]] = {
    Lit: _lit,
    EnumLit: lambda t, n: (repr(n.value), _ATOM),
    Var: lambda t, n: (f"next({n.name})" if n.next else n.name, _ATOM),
    Name: lambda t, n: (n.ident, _ATOM),
    Call: lambda t, n: (f"{n.fn}({', '.join(t(a) for a in n.args)})", _ATOM),
    Const: _const,
    Def: _def,
    Enabled: _def,
    Not: lambda t, n: (f"not {t(n.arg, _NOT)}", _NOT),
    Neg: lambda t, n: (f"-{t(n.arg, _ATOM)}", _UNARY),
    And: _nary("and", _AND),
    Or: _nary("or", _OR),
    Implies: lambda t, n: (f"{t(n.left, _IMPLIES + 1)} implies {t(n.right, _IMPLIES)}", _IMPLIES),
    Cmp: _binary,
    Arith: _binary,
    Abs: lambda t, n: (f"abs({t(n.arg)})", _ATOM),
    MinMax: lambda t, n: (f"{n.op}({t(n.left)}, {t(n.right)})", _ATOM),
    Ite: lambda t, n: (f"if {t(n.cond)} then {t(n.then)} else {t(n.orelse)}", _IMPLIES - 1),
}


def to_text(expr: Expr, *, expand: bool = False, constants_as_values: bool = False) -> str:
    """Render an expression as readable text in the spec's own syntax.

    Args:
        expr: A surface or typed expression.
        expand: Write definitions and ``enabled(F)`` out in full instead of by name.
        constants_as_values: Write constants as their values instead of their names.

    Example:
        >>> from medvla_safety.runtime.expr.parse import parse
        >>> to_text(parse("(a or b) and not (c)"))
        '(a or b) and not c'
    """
    return _Text(expand, constants_as_values)(expr)
