"""The closed set of expression nodes and their types.

Parsing produces *surface* nodes (:class:`Name`, :class:`Call`); type checking resolves them
into *typed* nodes, the only ones a backend ever sees. Every backend handles exactly the
classes in :data:`TYPED_NODES`; a test checks each backend covers them all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from fractions import Fraction
from typing import Final, Literal

__all__ = [
    "ARITH_OPS",
    "BOOL",
    "CMP_OPS",
    "INT",
    "REAL",
    "TYPED_NODES",
    "Abs",
    "And",
    "Arith",
    "Call",
    "Cmp",
    "Const",
    "Def",
    "Enabled",
    "EnumLit",
    "Expr",
    "Implies",
    "Ite",
    "Kind",
    "Lit",
    "MinMax",
    "Name",
    "Neg",
    "Not",
    "Or",
    "Type",
    "Value",
    "Var",
    "children",
    "enum_type",
    "walk",
]

Value = bool | int | Fraction | str
"""A value of the language: bool, int, exact rational (reals) or an enum member name."""


class Kind(Enum):
    """The kinds of type in the language."""

    BOOL = "bool"
    INT = "int"
    REAL = "real"
    ENUM = "enum"


@dataclass(frozen=True, slots=True)
class Type:
    """A type: bool, int, real, or a named enum with its members."""

    kind: Kind
    name: str = ""
    members: tuple[str, ...] = ()

    @property
    def numeric(self) -> bool:
        """True for int and real."""
        return self.kind in (Kind.INT, Kind.REAL)

    def __str__(self) -> str:
        if self.kind is Kind.ENUM:
            return f"enum {self.name}"
        return str(self.kind.value)


BOOL: Final = Type(Kind.BOOL)
INT: Final = Type(Kind.INT)
REAL: Final = Type(Kind.REAL)


def enum_type(name: str, members: tuple[str, ...]) -> Type:
    """The enum type called ``name`` with ``members``."""
    return Type(Kind.ENUM, name, members)


CMP_OPS: Final = ("==", "!=", "<", "<=", ">", ">=")
ARITH_OPS: Final = ("+", "-", "*", "/")


@dataclass(frozen=True, slots=True)
class _Node:
    pos: int = field(default=0, kw_only=True, compare=False)
    type: Type | None = field(default=None, kw_only=True, compare=False)


# ---- surface-only nodes (parser output, resolved by the checker) --------------------------


@dataclass(frozen=True, slots=True)
class Name(_Node):
    """An identifier before resolution (a state variable, constant or definition)."""

    ident: str


@dataclass(frozen=True, slots=True)
class Call(_Node):
    """``abs``/``min``/``max``/``next``/``enabled`` applied to arguments, before resolution."""

    fn: str
    args: tuple[Expr, ...]


# ---- typed nodes ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Lit(_Node):
    """A literal: ``true``, ``3``, ``0.35`` (reals are exact rationals)."""

    value: bool | int | Fraction


@dataclass(frozen=True, slots=True)
class EnumLit(_Node):
    """An enum member written as a quoted string, e.g. ``'aligning'``."""

    value: str


@dataclass(frozen=True, slots=True)
class Var(_Node):
    """A state variable; ``next`` marks its value in the following state (environment rules)."""

    name: str
    next: bool = False


@dataclass(frozen=True, slots=True)
class Const(_Node):
    """A named constant of the spec with its (checked) value."""

    name: str
    value: bool | int | Fraction


@dataclass(frozen=True, slots=True)
class Def(_Node):
    """A named definition (``vision_ready``), kept by name for reasons and reports."""

    name: str
    body: Expr


@dataclass(frozen=True, slots=True)
class Enabled(_Node):
    """``enabled(F)``: the guard of function ``F`` (properties only)."""

    function: str
    body: Expr


@dataclass(frozen=True, slots=True)
class Not(_Node):
    """Boolean negation."""

    arg: Expr


@dataclass(frozen=True, slots=True)
class Neg(_Node):
    """Arithmetic negation."""

    arg: Expr


@dataclass(frozen=True, slots=True)
class And(_Node):
    """Conjunction of two or more operands."""

    args: tuple[Expr, ...]


@dataclass(frozen=True, slots=True)
class Or(_Node):
    """Disjunction of two or more operands."""

    args: tuple[Expr, ...]


@dataclass(frozen=True, slots=True)
class Implies(_Node):
    """``left implies right``."""

    left: Expr
    right: Expr


@dataclass(frozen=True, slots=True)
class Cmp(_Node):
    """A comparison; ``==``/``!=`` also compare booleans and enum members."""

    op: Literal["==", "!=", "<", "<=", ">", ">="]
    left: Expr
    right: Expr


@dataclass(frozen=True, slots=True)
class Arith(_Node):
    """Linear arithmetic: ``+``, ``-``, and ``*``/``/`` with a constant operand."""

    op: Literal["+", "-", "*", "/"]
    left: Expr
    right: Expr


@dataclass(frozen=True, slots=True)
class Abs(_Node):
    """Absolute value."""

    arg: Expr


@dataclass(frozen=True, slots=True)
class MinMax(_Node):
    """``min(a, b)`` or ``max(a, b)``."""

    op: Literal["min", "max"]
    left: Expr
    right: Expr


@dataclass(frozen=True, slots=True)
class Ite(_Node):
    """``if cond then a else b``."""

    cond: Expr
    then: Expr
    orelse: Expr


Expr = (
    Name
    | Call
    | Lit
    | EnumLit
    | Var
    | Const
    | Def
    | Enabled
    | Not
    | Neg
    | And
    | Or
    | Implies
    | Cmp
    | Arith
    | Abs
    | MinMax
    | Ite
)

TYPED_NODES: Final[tuple[type, ...]] = (
    Lit,
    EnumLit,
    Var,
    Const,
    Def,
    Enabled,
    Not,
    Neg,
    And,
    Or,
    Implies,
    Cmp,
    Arith,
    Abs,
    MinMax,
    Ite,
)


def children(node: Expr) -> tuple[Expr, ...]:
    """The direct sub-expressions of ``node``."""
    if isinstance(node, (Not, Neg, Abs)):
        return (node.arg,)
    if isinstance(node, (And, Or)):
        return node.args
    if isinstance(node, (Implies, Cmp, Arith, MinMax)):
        return (node.left, node.right)
    if isinstance(node, Ite):
        return (node.cond, node.then, node.orelse)
    if isinstance(node, (Def, Enabled)):
        return (node.body,)
    if isinstance(node, Call):
        return node.args
    return ()


def walk(node: Expr) -> list[Expr]:
    """Every node of the tree, parents before children."""
    out: list[Expr] = []
    stack = [node]
    while stack:
        cur = stack.pop()
        out.append(cur)
        stack.extend(reversed(children(cur)))
    return out
