"""Name resolution and type checking: surface AST in, typed AST out.

The checker enforces the language's closed rules: booleans only where booleans go, enum
members only against their own enum, linear arithmetic only (``*`` and ``/`` need a constant
side, division by a non-zero constant), ``next(x)`` only in environment rules, ``enabled(F)``
only in properties, and hidden (ground-truth) variables never in anything the gate evaluates.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal

from medvla_safety.errors import SpecError, closest
from medvla_safety.runtime.expr.nodes import (
    BOOL,
    INT,
    REAL,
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
    Kind,
    Lit,
    MinMax,
    Name,
    Neg,
    Not,
    Or,
    Type,
    Var,
    walk,
)
from medvla_safety.runtime.expr.parse import Source, parse

__all__ = ["Scope", "VarInfo", "check", "check_text", "is_constant", "state_vars"]

VarKind = Literal["observed", "controlled", "hidden"]


@dataclass(frozen=True, slots=True)
class VarInfo:
    """A state variable as the checker and backends see it.

    Attributes:
        name: The variable's name.
        type: Its type.
        kind: ``observed`` (measured each cycle), ``controlled`` (changed by effects only) or
            ``hidden`` (ground truth the gate never sees).
        lo: Lower bound for numeric variables.
        hi: Upper bound for numeric variables.
    """

    name: str
    type: Type
    kind: VarKind = "observed"
    lo: int | Fraction | None = None
    hi: int | Fraction | None = None


@dataclass(frozen=True)
class Scope:
    """What names mean in one context, and which constructs that context allows."""

    variables: Mapping[str, VarInfo] = field(default_factory=dict)
    constants: Mapping[str, Const] = field(default_factory=dict)
    definitions: Mapping[str, Def] = field(default_factory=dict)
    guards: Mapping[str, Expr] = field(default_factory=dict)
    allow_next: bool = False
    allow_hidden: bool = True
    allow_enabled: bool = False
    allow_state: bool = True
    context: str = "expression"

    def with_(self, **changes: object) -> Scope:
        """A copy with some fields changed."""
        from dataclasses import replace

        return replace(self, **changes)  # type: ignore[arg-type]


def is_constant(expr: Expr) -> bool:
    """True when ``expr`` reads no state variable (its value is known at load time)."""
    return not any(isinstance(n, Var) for n in walk(expr))


def state_vars(expr: Expr) -> set[tuple[str, bool]]:
    """The ``(variable, next)`` pairs ``expr`` reads, through definitions and guards."""
    return {(n.name, n.next) for n in walk(expr) if isinstance(n, Var)}


def _join(a: Type, b: Type) -> Type:
    return INT if a == INT and b == INT else REAL


class _Checker:
    def __init__(self, scope: Scope, src: Source) -> None:
        self.scope = scope
        self.src = src

    def fail(self, message: str, node: Expr, hint: str | None = None) -> SpecError:
        return self.src.error(message, node.pos, hint)

    def typed(self, node: Expr, expect: Type | None = None) -> Expr:
        out = self._typed(node, expect)
        assert out.type is not None
        return out

    def expect_type(self, node: Expr, want: Type, what: str) -> Expr:
        out = self.typed(node, want if want.kind is Kind.ENUM else None)
        got = out.type
        assert got is not None
        ok = got == want or (want == REAL and got == INT)
        if not ok:
            raise self.fail(f"{what} must be {want}, but this is {got}", node)
        return out

    def _typed(self, node: Expr, expect: Type | None) -> Expr:
        if isinstance(node, Lit):
            if isinstance(node.value, bool):
                t = BOOL
            elif isinstance(node.value, int):
                t = INT
            else:
                t = REAL
            return Lit(node.value, pos=node.pos, type=t)
        if isinstance(node, EnumLit):
            if expect is None or expect.kind is not Kind.ENUM:
                raise self.fail(
                    f"the quoted name {node.value!r} is an enum member, but nothing here says "
                    "which enum",
                    node,
                    "compare it with an enum variable, e.g. phase == 'aligning'",
                )
            if node.value not in expect.members:
                near = closest(node.value, expect.members)
                hint = (
                    f"did you mean {near!r}?" if near else f"members: {', '.join(expect.members)}"
                )
                raise self.fail(f"{node.value!r} is not a member of {expect}", node, hint)
            return EnumLit(node.value, pos=node.pos, type=expect)
        if isinstance(node, Name):
            return self.resolve(node)
        if isinstance(node, Call):
            return self.call(node)
        if isinstance(node, Not):
            return Not(
                self.expect_type(node.arg, BOOL, "the operand of 'not'"), pos=node.pos, type=BOOL
            )
        if isinstance(node, Neg):
            arg = self.typed(node.arg)
            if not arg.type or not arg.type.numeric:
                raise self.fail(f"'-' needs a number, but this is {arg.type}", node.arg)
            return Neg(arg, pos=node.pos, type=arg.type)
        if isinstance(node, (And, Or)):
            word = "and" if isinstance(node, And) else "or"
            args = tuple(self.expect_type(a, BOOL, f"an operand of '{word}'") for a in node.args)
            return type(node)(args, pos=node.pos, type=BOOL)
        if isinstance(node, Implies):
            left = self.expect_type(node.left, BOOL, "the left side of 'implies'")
            right = self.expect_type(node.right, BOOL, "the right side of 'implies'")
            return Implies(left, right, pos=node.pos, type=BOOL)
        if isinstance(node, Cmp):
            return self.cmp(node)
        if isinstance(node, Arith):
            return self.arith(node)
        if isinstance(node, Abs):
            arg = self.typed(node.arg)
            return Abs(arg, pos=node.pos, type=arg.type)
        if isinstance(node, MinMax):
            left, right = self.numeric(node.left, node.op), self.numeric(node.right, node.op)
            assert left.type and right.type
            return MinMax(node.op, left, right, pos=node.pos, type=_join(left.type, right.type))
        if isinstance(node, Ite):
            cond = self.expect_type(node.cond, BOOL, "the condition of 'if'")
            then, orelse = self.same_type(node.then, node.orelse, expect, "the branches of 'if'")
            assert then.type and orelse.type
            t = then.type
            if then.type.numeric:
                t = _join(then.type, orelse.type)
            return Ite(cond, then, orelse, pos=node.pos, type=t)
        if isinstance(node, (Var, Const, Def, Enabled)):
            return node  # already typed (e.g. a definition body reused)
        raise self.fail(f"unsupported expression node {type(node).__name__}", node)

    def numeric(self, node: Expr, what: str) -> Expr:
        out = self.typed(node)
        if not out.type or not out.type.numeric:
            raise self.fail(f"'{what}' needs numbers, but this is {out.type}", node)
        return out

    def same_type(self, a: Expr, b: Expr, expect: Type | None, what: str) -> tuple[Expr, Expr]:
        if isinstance(a, EnumLit) and not isinstance(b, EnumLit):
            tb = self.typed(b, expect)
            ta = self.typed(a, tb.type)
        else:
            ta = self.typed(a, expect)
            tb = self.typed(b, ta.type if ta.type and ta.type.kind is Kind.ENUM else expect)
        assert ta.type and tb.type
        if ta.type.numeric and tb.type.numeric:
            return ta, tb
        if ta.type != tb.type:
            raise self.fail(f"{what} have different types: {ta.type} and {tb.type}", b)
        return ta, tb

    def cmp(self, node: Cmp) -> Expr:
        if isinstance(node.left, EnumLit) and isinstance(node.right, EnumLit):
            raise self.fail("comparing two quoted names; one side must be a variable", node)
        left, right = self.same_type(node.left, node.right, None, f"the sides of '{node.op}'")
        assert left.type
        if node.op not in ("==", "!=") and not left.type.numeric:
            raise self.fail(f"'{node.op}' orders numbers, but the sides are {left.type}", node)
        return Cmp(node.op, left, right, pos=node.pos, type=BOOL)

    def arith(self, node: Arith) -> Expr:
        left, right = self.numeric(node.left, node.op), self.numeric(node.right, node.op)
        assert left.type and right.type
        if node.op == "*" and not (is_constant(left) or is_constant(right)):
            raise self.fail(
                "multiplying two state-dependent terms is not linear arithmetic",
                node,
                "one side of '*' must be a constant",
            )
        if node.op == "/":
            if not is_constant(right):
                raise self.fail("the divisor must be a constant", node.right)
            from medvla_safety.runtime.expr.reference import evaluate

            if evaluate(right, {}) == 0:
                raise self.fail("division by zero", node.right)
            return Arith("/", left, right, pos=node.pos, type=REAL)
        return Arith(node.op, left, right, pos=node.pos, type=_join(left.type, right.type))

    def resolve(self, node: Name) -> Expr:
        s = self.scope
        name = node.ident
        if name in s.variables:
            if not s.allow_state:
                raise self.fail(
                    f"{s.context} must be known at load time, but {name!r} is a state variable",
                    node,
                )
            info = s.variables[name]
            if info.kind == "hidden" and not s.allow_hidden:
                raise self.fail(
                    f"{s.context} reads {name!r}, a hidden (ground-truth) variable the gate "
                    "never sees",
                    node,
                    "guards may only read observed and controlled variables",
                )
            return Var(name, pos=node.pos, type=info.type)
        if name in s.constants:
            c = s.constants[name]
            return Const(c.name, c.value, pos=node.pos, type=c.type)
        if name in s.definitions:
            d = s.definitions[name]
            if not s.allow_state and not is_constant(d.body):
                raise self.fail(f"{s.context} must be known at load time", node)
            if not s.allow_hidden:
                hidden = sorted(
                    v
                    for v, _ in state_vars(d.body)
                    if v in s.variables and s.variables[v].kind == "hidden"
                )
                if hidden:
                    raise self.fail(
                        f"definition {name!r} reads hidden variable {hidden[0]!r}, which "
                        f"{s.context} may not read",
                        node,
                    )
            return Def(name, d.body, pos=node.pos, type=d.type)
        if name in s.guards:
            raise self.fail(f"{name!r} is a function, not a value", node, f"write enabled({name})")
        pool = [*s.variables, *s.constants, *s.definitions]
        near = closest(name, pool)
        raise self.fail(f"unknown name {name!r}", node, f"did you mean {near!r}?" if near else None)

    def call(self, node: Call) -> Expr:
        s = self.scope
        fn, args = node.fn, node.args
        arity = {"abs": 1, "min": 2, "max": 2, "next": 1, "enabled": 1}[fn]
        if len(args) != arity:
            raise self.fail(f"{fn}() takes {arity} argument(s), got {len(args)}", node)
        if fn == "abs":
            arg = self.numeric(args[0], "abs")
            return Abs(arg, pos=node.pos, type=arg.type)
        if fn in ("min", "max"):
            left, right = self.numeric(args[0], fn), self.numeric(args[1], fn)
            assert left.type and right.type
            return MinMax(fn, left, right, pos=node.pos, type=_join(left.type, right.type))  # type: ignore[arg-type]
        if fn == "next":
            if not s.allow_next:
                raise self.fail(
                    f"next() is only allowed in environment rules, not in {s.context}", node
                )
            arg = args[0]
            if not isinstance(arg, Name) or arg.ident not in s.variables:
                raise self.fail("next() takes a state variable", arg)
            info = s.variables[arg.ident]
            if info.kind == "hidden" and not s.allow_hidden:
                raise self.fail(f"{s.context} may not read hidden variable {arg.ident!r}", arg)
            return Var(arg.ident, True, pos=node.pos, type=info.type)
        # enabled(F)
        if not s.allow_enabled:
            raise self.fail(f"enabled() is only allowed in properties, not in {s.context}", node)
        arg = args[0]
        if not isinstance(arg, Name) or arg.ident not in s.guards:
            near = closest(arg.ident, s.guards) if isinstance(arg, Name) else None
            raise self.fail(
                "enabled() takes a function name", arg, f"did you mean {near!r}?" if near else None
            )
        return Enabled(arg.ident, s.guards[arg.ident], pos=node.pos, type=BOOL)


def check(expr: Expr, scope: Scope, src: Source | None = None, expect: Type = BOOL) -> Expr:
    """Resolve names and check types; return the typed expression.

    Args:
        expr: A surface AST from :func:`~medvla_safety.runtime.expr.parse.parse`.
        scope: What names mean and which constructs are allowed here.
        src: Where the text came from, for error locations.
        expect: The type the context needs (``BOOL`` for guards; a variable's type for effects).

    Raises:
        SpecError: On an unknown name, a type error, non-linear arithmetic or a construct the
            context does not allow.
    """
    src = src or Source("")
    checker = _Checker(scope, src)
    return checker.expect_type(expr, expect, scope.context)


def check_text(text: str | Source, scope: Scope, expect: Type = BOOL) -> Expr:
    """Parse and check in one step.

    Example:
        >>> from medvla_safety.runtime.expr.nodes import BOOL
        >>> scope = Scope(variables={"ok": VarInfo("ok", BOOL)})
        >>> check_text("not ok", scope).type == BOOL
        True
    """
    src = text if isinstance(text, Source) else Source(text)
    return check(parse(src), scope, src, expect)
