"""The expression language: one typed AST, several walkers.

``parse`` → surface AST; ``check`` → typed AST; then :func:`evaluate` (exact reference),
:func:`compile_predicate` (runtime gate), :func:`to_text` (reports) and, in the prover only,
``medvla_safety.runtime.expr.to_z3``.
"""

from medvla_safety.runtime.expr.check import (
    Scope,
    VarInfo,
    check,
    check_text,
    is_constant,
    state_vars,
)
from medvla_safety.runtime.expr.compile import compile_predicate, compile_value
from medvla_safety.runtime.expr.nodes import (
    BOOL,
    INT,
    REAL,
    TYPED_NODES,
    Expr,
    Kind,
    Type,
    enum_type,
)
from medvla_safety.runtime.expr.parse import Source, parse
from medvla_safety.runtime.expr.reference import Failure, evaluate, exact, explain
from medvla_safety.runtime.expr.text import format_value, to_text

__all__ = [
    "BOOL",
    "INT",
    "REAL",
    "TYPED_NODES",
    "Expr",
    "Failure",
    "Kind",
    "Scope",
    "Source",
    "Type",
    "VarInfo",
    "check",
    "check_text",
    "compile_predicate",
    "compile_value",
    "enum_type",
    "evaluate",
    "exact",
    "explain",
    "format_value",
    "is_constant",
    "parse",
    "state_vars",
    "to_text",
]
