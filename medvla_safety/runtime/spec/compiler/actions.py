"""Compiling the functions and operator actions: guard clauses and effects."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

from medvla_safety.errors import closest
from medvla_safety.runtime.expr.check import Scope
from medvla_safety.runtime.expr.nodes import BOOL, And, Expr, Lit
from medvla_safety.runtime.expr.text import to_text
from medvla_safety.runtime.spec.compiled import Clause, Effect, Function
from medvla_safety.runtime.spec.compiler.context import CompileContext
from medvla_safety.runtime.spec.model import BetweenModel, ClauseModel, FunctionModel, OneOfModel
from medvla_safety.runtime.spec.yaml_source import PathKey

__all__ = ["compile_actions", "compile_clauses", "compile_effects"]


def compile_clauses(
    ctx: CompileContext, requires: object, path: PathKey, scope: Scope
) -> tuple[Clause, ...]:
    """The named clauses of a ``requires`` (one expression or a list); ids unique."""
    items = requires if isinstance(requires, list) else [requires]
    out: list[Clause] = []
    for i, item in enumerate(items):
        ipath: PathKey = (*path, i) if isinstance(requires, list) else path
        if isinstance(item, str):
            text, cid, desc = item, None, None
            if item.strip() in ctx.definitions or item.strip() in ctx.variables:
                cid = item.strip()
        else:
            assert isinstance(item, ClauseModel)
            text, cid, desc = item.expr, item.id, item.description
            ipath = (*ipath, "expr")
        typed = ctx.expr(text, ipath, scope)
        if typed is None:
            continue
        out.append(Clause(cid or f"requires[{i}]", typed, text.strip(), desc))
    ids = [c.id for c in out]
    for cid in {c for c in ids if ids.count(c) > 1}:
        ctx.issue(f"clause id {cid!r} is used twice", path)
    return tuple(out)


def compile_actions(ctx: CompileContext, section: str, *, is_operator: bool) -> dict[str, Function]:
    """The functions (or the operator actions) with their guards and effects."""
    raw_actions = ctx.model.operator if is_operator else ctx.model.functions
    out: dict[str, Function] = {}
    for name, raw in raw_actions.items():
        path: PathKey = (section, name)
        kind = "operator action" if is_operator else "function"
        guard_scope = ctx.scope(f"the guard of {kind} {name!r}", allow_hidden=False)
        clauses = compile_clauses(ctx, raw.requires, (*path, "requires"), guard_scope)
        guard: Expr
        if not clauses:
            guard = Lit(True, type=BOOL)
        elif len(clauses) == 1:
            guard = clauses[0].expr
        else:
            guard = And(tuple(c.expr for c in clauses), type=BOOL)
        effects = compile_effects(ctx, name, kind, raw.effect, (*path, "effect"))
        category = raw.category if isinstance(raw, FunctionModel) else "operator"
        out[name] = Function(name, category, raw.description, clauses, guard, effects, is_operator)
    return out


def compile_effects(
    ctx: CompileContext, owner: str, kind: str, raw: Mapping[str, object], path: PathKey
) -> tuple[Effect, ...]:
    """What an action does to each variable it names, typed against the variable."""
    out: list[Effect] = []
    for var_name, value in raw.items():
        vpath: PathKey = (*path, var_name)
        var = ctx.variables.get(var_name)
        if var is None:
            near = closest(var_name, ctx.variables)
            ctx.issue(
                f"effect of {owner!r} sets unknown variable {var_name!r}",
                vpath,
                f"did you mean {near!r}?" if near else None,
            )
            continue
        controlled = var.kind == "controlled"
        scope = ctx.scope(
            f"the effect of {kind} {owner!r} on {var_name!r}", allow_hidden=not controlled
        )
        if isinstance(value, str) and value.strip() == "any":
            if controlled:
                ctx.issue(
                    f"controlled variable {var_name!r} needs a deterministic effect",
                    vpath,
                    "the loop must be able to compute it",
                )
                continue
            out.append(Effect(var_name, "any", (), "any"))
            continue
        if isinstance(value, BetweenModel | OneOfModel):
            if controlled:
                ctx.issue(f"controlled variable {var_name!r} needs a deterministic effect", vpath)
                continue
            if isinstance(value, BetweenModel):
                if not var.type.numeric:
                    ctx.issue(
                        f"'between' needs a number variable, {var_name!r} is {var.type}", vpath
                    )
                    continue
                items: Sequence[object] = value.between
                ekind: Literal["between", "one_of"] = "between"
            else:
                items, ekind = value.one_of, "one_of"
            typed_items = [
                ctx.literal_or_expr(v, (*vpath, ekind, i), scope, var.type)
                for i, v in enumerate(items)
            ]
            if all(t is not None for t in typed_items):
                exprs = tuple(t for t in typed_items if t is not None)
                text = f"{ekind}({', '.join(to_text(e) for e in exprs)})"
                out.append(Effect(var_name, ekind, exprs, text))
            continue
        typed = ctx.literal_or_expr(value, vpath, scope, var.type)
        if typed is not None:
            out.append(Effect(var_name, "set", (typed,), to_text(typed)))
    return tuple(out)
