"""Compiling the constants, state variables, definitions and initial condition."""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction
from typing import Any

from medvla_safety.errors import SpecError, closest
from medvla_safety.runtime.expr.check import Scope
from medvla_safety.runtime.expr.nodes import (
    BOOL,
    INT,
    REAL,
    Cmp,
    Const,
    Def,
    Expr,
    Kind,
    Lit,
    Type,
    Var,
    enum_type,
)
from medvla_safety.runtime.expr.parse import KEYWORDS, parse
from medvla_safety.runtime.expr.text import format_value, to_text
from medvla_safety.runtime.spec.compiled import MAX_INT_MAGNITUDE, Clause, Variable
from medvla_safety.runtime.spec.compiler.context import CompileContext, exact_number
from medvla_safety.runtime.spec.model import ConstantModel, DefinitionModel
from medvla_safety.runtime.spec.yaml_source import PathKey

__all__ = [
    "compile_constants",
    "compile_definitions",
    "compile_init",
    "compile_variables",
    "initial_value",
]


def compile_constants(ctx: CompileContext) -> None:
    """The constants as exact values, with their load-time checks."""
    for name, raw in ctx.model.constants.items():
        path: PathKey = ("constants", name)
        if name in KEYWORDS:
            ctx.issue(f"{name!r} is a keyword and cannot name a constant", path)
            continue
        # a bare number is not wrapped in a ConstantModel: its validator would raise
        cm = raw if isinstance(raw, ConstantModel) else None
        written = cm.value if cm is not None else raw
        value: bool | int | Fraction
        if isinstance(written, bool):
            value, t = written, BOOL
        else:
            vpath = (*path, "value") if cm is not None else path
            try:
                value = ctx.number(written, vpath)
            except ValueError as exc:
                ctx.issue(f"constant {name!r}: {exc}", vpath)
                continue
            t = INT if isinstance(value, int) else REAL
            shown = format_value(value)
            if cm is not None and cm.positive and value <= 0:
                ctx.issue(f"constant {name!r} must be positive, but is {shown}", path)
            if cm is not None and cm.non_negative and value < 0:
                ctx.issue(f"constant {name!r} must not be negative, but is {shown}", path)
        ctx.constants[name] = Const(name, value, type=t)
    for suffix_lo, suffix_hi in (("_lo", "_hi"), ("_min", "_max")):
        for name, c in ctx.constants.items():
            if not name.endswith(suffix_lo):
                continue
            other = name[: -len(suffix_lo)] + suffix_hi
            if other in ctx.constants:
                lo, hi = c.value, ctx.constants[other].value
                if isinstance(lo, bool) or isinstance(hi, bool):
                    continue
                if not lo < hi:
                    ctx.issue(
                        f"constant {name!r} ({format_value(lo)}) must be below "
                        f"{other!r} ({format_value(hi)})",
                        ("constants", name),
                    )


def compile_variables(ctx: CompileContext) -> None:
    """The state variables: types, domains, measurements and initial values."""
    pending: list[tuple[str, Any]] = []
    for name, raw in ctx.model.state.items():
        path: PathKey = ("state", name)
        if name in KEYWORDS:
            ctx.issue(f"{name!r} is a keyword and cannot name a variable", path)
            continue
        if name in ctx.constants:
            ctx.issue(f"{name!r} names both a constant and a variable", path)
            continue
        lo = hi = None
        if raw.type == "bool":
            t = BOOL
            if raw.range is not None or raw.values is not None:
                ctx.issue(f"boolean {name!r} takes no range or values", path)
        elif raw.type == "enum":
            if not raw.values:
                ctx.issue(f"enum {name!r} needs 'values'", path)
                continue
            if len(set(raw.values)) != len(raw.values):
                ctx.issue(f"enum {name!r} lists a value twice", (*path, "values"))
            t = enum_type(name, tuple(raw.values))
            if raw.range is not None:
                ctx.issue(f"enum {name!r} takes no range", path)
        else:
            t = INT if raw.type == "int" else REAL
            if t == REAL and raw.kind == "controlled":
                ctx.issue(
                    f"controlled variable {name!r} cannot be real",
                    (*path, "type"),
                    "the proof computes a controlled variable's effects exactly and the gate "
                    "would in floats (0.1 + 0.2 != 0.3); use an int in a finer unit, or an "
                    "observed variable",
                )
            if raw.range is None:
                ctx.issue(
                    f"{raw.type} variable {name!r} needs a range [lo, hi]",
                    path,
                    "every number the gate reads must have a domain",
                )
                continue
            lo = ctx.bound(raw.range[0], (*path, "range", 0))
            hi = ctx.bound(raw.range[1], (*path, "range", 1))
            if lo is None or hi is None:
                continue
            if t == INT and (Fraction(lo).denominator != 1 or Fraction(hi).denominator != 1):
                ctx.issue(f"int variable {name!r} needs whole-number bounds", (*path, "range"))
                continue
            if t == INT:
                lo, hi = int(lo), int(hi)
                if max(abs(lo), abs(hi)) > MAX_INT_MAGNITUDE:
                    ctx.issue(f"int variable {name!r} exceeds ±2^53", (*path, "range"))
            if not lo <= hi or (t == REAL and lo == hi):
                ctx.issue(
                    f"range of {name!r} is empty or a point: [{format_value(lo)}, "
                    f"{format_value(hi)}]",
                    (*path, "range"),
                )
        if raw.values is not None and raw.type != "enum":
            ctx.issue(f"only enums take 'values' ({name!r} is {raw.type})", path)
        initial = initial_value(ctx, name, raw, t, lo, hi, path)
        ctx.variables[name] = Variable(
            name,
            t,
            raw.kind,
            lo,
            hi,
            raw.unit,
            raw.description,
            raw.measures,
            initial=initial,
        )
        pending.append((name, raw))
    # measurement links, once every variable is known
    _link_measurements(ctx, pending)


def _link_measurements(ctx: CompileContext, pending: list[tuple[str, Any]]) -> None:
    """Each measurement's hidden variable, error bound and ``valid_when``, checked."""
    for name, raw in pending:
        path = ("state", name)
        var = ctx.variables[name]
        if raw.measures is None:
            if raw.error_bound is not None or raw.valid_when is not None:
                ctx.issue(
                    f"{name!r} has an error bound but measures nothing",
                    path,
                    "add 'measures: <hidden variable>'",
                )
            continue
        target = ctx.variables.get(raw.measures)
        if target is None:
            near = closest(raw.measures, ctx.variables)
            ctx.issue(
                f"{name!r} measures unknown variable {raw.measures!r}",
                (*path, "measures"),
                f"did you mean {near!r}?" if near else None,
            )
            continue
        if target.kind != "hidden":
            ctx.issue(
                f"{name!r} measures {raw.measures!r}, which must be kind: hidden",
                (*path, "measures"),
            )
        if var.kind == "hidden":
            ctx.issue(f"hidden variable {name!r} cannot be a measurement", path)
        if not (var.type.numeric and target.type.numeric):
            ctx.issue(f"{name!r} and {raw.measures!r} must both be numbers", path)
            continue
        if raw.error_bound is None:
            ctx.issue(
                f"{name!r} measures {raw.measures!r} but gives no error_bound",
                path,
                "add 'error_bound: <constant>'",
            )
            continue
        bound = ctx.bound(raw.error_bound, (*path, "error_bound"))
        if bound is None:
            continue
        if bound < 0:
            ctx.issue(f"error bound of {name!r} is negative", (*path, "error_bound"))
        valid_when = None
        if raw.valid_when is not None:
            valid_when = ctx.expr(
                raw.valid_when,
                (*path, "valid_when"),
                ctx.scope(f"valid_when of {name!r}", allow_hidden=False),
            )
        ctx.variables[name] = dataclasses.replace(
            var, error_bound=Fraction(bound), valid_when=valid_when
        )


def initial_value(
    ctx: CompileContext, name: str, raw: Any, t: Type, lo: Any, hi: Any, path: PathKey
) -> bool | int | float | str | None:
    """A controlled variable's initial value, checked against its type and range."""
    value = raw.initial
    if value is None:
        return None
    ipath: PathKey = (*path, "initial")
    if raw.kind != "controlled":
        ctx.issue(
            f"only controlled variables take an initial value ({name!r} is {raw.kind})",
            ipath,
            "state initial conditions in 'init' instead",
        )
        return None
    ok = {
        Kind.BOOL: isinstance(value, bool),
        Kind.INT: isinstance(value, int) and not isinstance(value, bool),
        Kind.REAL: isinstance(value, int | float) and not isinstance(value, bool),
        Kind.ENUM: isinstance(value, str) and value in t.members,
    }[t.kind]
    if not ok or (isinstance(value, float) and not math.isfinite(value)):
        ctx.issue(f"initial value {value!r} of {name!r} is not a {t}", ipath)
        return None
    if t.numeric and lo is not None and hi is not None and not lo <= exact_number(value) <= hi:
        ctx.issue(f"initial value {value!r} of {name!r} is outside its range", ipath)
        return None
    return float(value) if t.kind is Kind.REAL else value


def compile_definitions(ctx: CompileContext) -> None:
    """The definitions, typed in dependency order (a cycle is a problem)."""
    raw_defs = {
        n: (d.expr if isinstance(d, DefinitionModel) else d)
        for n, d in ctx.model.definitions.items()
    }
    state: dict[str, str] = {}

    def resolve(name: str, chain: tuple[str, ...]) -> None:
        if state.get(name) == "done":
            return
        if name in chain:
            cycle = " -> ".join((*chain[chain.index(name) :], name))
            ctx.issue(f"definitions refer to each other in a cycle: {cycle}", ("definitions", name))
            state[name] = "done"
            return
        text = raw_defs[name]
        try:
            surface = parse(text)
        except SpecError:
            surface = None
        if surface is not None:
            from medvla_safety.runtime.expr.nodes import Name, walk

            for n in walk(surface):
                if isinstance(n, Name) and n.ident in raw_defs and n.ident != name:
                    resolve(n.ident, (*chain, name))
        path: PathKey = ("definitions", name)
        if isinstance(ctx.model.definitions[name], DefinitionModel):
            path = (*path, "expr")
        typed = _any_type(ctx, text, path, ctx.scope(f"definition {name!r}"))
        if typed is not None:
            ctx.definitions[name] = Def(name, typed, type=typed.type)
        state[name] = "done"

    for name in raw_defs:
        if name in KEYWORDS or name in ctx.variables or name in ctx.constants:
            ctx.issue(
                f"definition {name!r} clashes with a keyword, variable or constant",
                ("definitions", name),
            )
            continue
        resolve(name, ())


def _any_type(ctx: CompileContext, text: str, path: PathKey, scope: Scope) -> Expr | None:
    from medvla_safety.runtime.expr.check import _Checker
    from medvla_safety.runtime.expr.parse import Source

    src = ctx.located.source(text, path) if ctx.located else Source(text)
    try:
        return _Checker(scope, src).typed(parse(src))
    except SpecError as err:
        ctx.issues.extend(err.issues)
        return None


def compile_init(ctx: CompileContext) -> tuple[Clause, ...]:
    """The initial condition: the controlled variables' initial values and ``init``."""
    from medvla_safety.runtime.expr.nodes import EnumLit

    scope = ctx.scope("the initial condition")
    out = []
    for v in ctx.variables.values():
        if v.initial is None:
            continue
        value: Expr
        if v.type.kind is Kind.ENUM:
            value = EnumLit(str(v.initial), type=v.type)
        elif v.type.kind is Kind.BOOL:
            value = Lit(bool(v.initial), type=BOOL)
        else:
            num = exact_number(v.initial)
            value = Lit(num, type=INT if isinstance(num, int) else REAL)
        cond = Cmp("==", Var(v.name, type=v.type), value, type=BOOL)
        out.append(Clause(f"initial:{v.name}", cond, to_text(cond)))
    for i, text in enumerate(ctx.model.init):
        typed = ctx.expr(text, ("init", i), scope)
        if typed is not None:
            out.append(Clause(f"init[{i}]", typed, text.strip()))
    return tuple(out)
