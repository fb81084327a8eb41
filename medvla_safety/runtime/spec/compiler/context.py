"""The compiler's shared context: the document, what is compiled so far, the problems found."""

from __future__ import annotations

import math
from fractions import Fraction

from medvla_safety.errors import SpecError, SpecIssue, closest
from medvla_safety.runtime.expr.check import Scope, check
from medvla_safety.runtime.expr.nodes import BOOL, INT, REAL, Const, Def, Expr, Kind, Lit, Type
from medvla_safety.runtime.expr.numeral import NumeralError, check_magnitude
from medvla_safety.runtime.expr.parse import parse
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.expr.text import format_value
from medvla_safety.runtime.spec.compiled import Function, Variable
from medvla_safety.runtime.spec.model import SpecModel
from medvla_safety.runtime.spec.yaml_source import Located, PathKey

__all__ = ["CompileContext", "exact_number"]


def exact_number(value: object) -> int | Fraction:
    """A number of the document as an exact value: 0.35 means 7/20, not the float nearest it.

    This reads a Python number (a mapping source); numerals of a YAML file are read from
    their source text by the loader (:meth:`CompileContext.number`).

    Raises:
        TypeError: For a boolean or a non-number.
        NumeralError: For infinity, NaN or a magnitude beyond the largest float.
    """
    if isinstance(value, bool):
        raise TypeError("a boolean is not a number")
    if isinstance(value, int):
        return check_magnitude(value, str(value))
    if isinstance(value, float):
        if not math.isfinite(value):
            raise NumeralError(f"{value!r} is not a finite number")
        return Fraction(repr(value))
    raise TypeError(f"{value!r} is not a number")


class CompileContext:
    """What every section of the compiler shares.

    It holds the document, the names compiled so far and the problems found (all reported
    at once).
    """

    def __init__(self, model: SpecModel, located: Located | None) -> None:
        self.model = model
        self.located = located
        self.issues: list[SpecIssue] = []
        self.constants: dict[str, Const] = {}
        self.variables: dict[str, Variable] = {}
        self.definitions: dict[str, Def] = {}
        self.functions: dict[str, Function] = {}
        self.operator: dict[str, Function] = {}

    def issue(self, message: str, path: PathKey, hint: str | None = None) -> None:
        """Record a problem at ``path`` (located in the file when the source is known)."""
        if self.located is not None:
            self.issues.append(self.located.issue(message, path, hint))
        else:
            from medvla_safety.runtime.spec.yaml_source import format_path

            self.issues.append(SpecIssue(message, path=format_path(path), hint=hint))

    def expr(self, text: str, path: PathKey, scope: Scope, expect: Type = BOOL) -> Expr | None:
        """Parse and type-check ``text``; None (with the problems recorded) when it is wrong."""
        from medvla_safety.runtime.expr.parse import Source
        from medvla_safety.runtime.spec.yaml_source import format_path

        src = (
            self.located.source(text, path)
            if self.located is not None
            else Source(text, path=format_path(path))
        )
        try:
            return check(parse(src), scope, src, expect)
        except SpecError as err:
            self.issues.extend(err.issues)
            return None

    def scope(self, context: str, **flags: bool) -> Scope:
        """The names an expression may use here (``context`` names the place in messages)."""
        return Scope(
            variables={n: v.info for n, v in self.variables.items()},
            constants=self.constants,
            definitions=self.definitions,
            guards={n: a.guard for n, a in self.functions.items()},
            context=context,
            **flags,
        )

    def number(self, value: object, path: PathKey) -> int | Fraction:
        """The exact value of the number at ``path``.

        As written in the file when it came from one (``8.00000000000000000001`` is not 8),
        else :func:`exact_number` of ``value``.
        """
        if self.located is not None and path in self.located.numerals:
            return self.located.numerals[path]
        return exact_number(value)

    def bound(self, raw: object, path: PathKey) -> int | Fraction | None:
        """A range bound: a number or an expression over constants, as an exact value."""
        if isinstance(raw, str):
            scope = Scope(constants=self.constants, allow_state=False, context="a bound")
            typed = self.expr(raw, path, scope, REAL)
            if typed is None:
                return None
            value = evaluate(typed, {})
            assert isinstance(value, int | Fraction) and not isinstance(value, bool)
            try:
                return check_magnitude(value, raw)
            except NumeralError as exc:
                self.issue(str(exc), path)
                return None
        try:
            return self.number(raw, path)
        except (TypeError, ValueError) as exc:
            self.issue(str(exc), path)
            return None

    def int_bound(self, raw: object, path: PathKey) -> int | None:
        """A non-negative whole-number bound (None when absent or wrong)."""
        if raw is None:
            return None
        value = self.bound(raw, path)
        if value is None:
            return None
        if Fraction(value).denominator != 1 or value < 0:
            self.issue(f"{raw!r} must be a non-negative whole number", path)
            return None
        return int(value)

    def function_ref(self, name: str, path: PathKey, *, operator_ok: bool = False) -> bool:
        """True when ``name`` is a function (or operator action); else record a problem."""
        if name in self.functions:
            return True
        if operator_ok and name.startswith("operator:") and name[9:] in self.operator:
            return True
        pool = (
            [*self.functions, *(f"operator:{n}" for n in self.operator)]
            if operator_ok
            else list(self.functions)
        )
        near = closest(name, pool)
        self.issue(f"unknown function {name!r}", path, f"did you mean {near!r}?" if near else None)
        return False

    def literal_or_expr(self, value: object, path: PathKey, scope: Scope, t: Type) -> Expr | None:
        """An effect value: a literal of the variable's type or an expression."""
        if isinstance(value, bool):
            if t.kind is not Kind.BOOL:
                self.issue(f"{value} is a boolean, but the variable is {t}", path)
                return None
            return Lit(value, type=BOOL)
        if isinstance(value, int | float):
            try:
                num = self.number(value, path)
            except ValueError as exc:
                self.issue(str(exc), path)
                return None
            if not t.numeric:
                self.issue(f"{format_value(num)} is a number, but the variable is {t}", path)
                return None
            if t == INT and not isinstance(num, int):
                self.issue(
                    f"{format_value(num)} is not a whole number, but the variable is int", path
                )
                return None
            return Lit(num, type=INT if isinstance(num, int) else REAL)
        assert isinstance(value, str)
        if t.kind is Kind.ENUM and value.strip() in t.members:
            from medvla_safety.runtime.expr.nodes import EnumLit

            return EnumLit(value.strip(), type=t)
        return self.expr(value, path, scope, t)
