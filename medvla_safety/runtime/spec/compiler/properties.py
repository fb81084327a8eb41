"""Compiling the properties to prove."""

from __future__ import annotations

from typing import Any

from medvla_safety.errors import closest
from medvla_safety.runtime.expr.nodes import BOOL, INT
from medvla_safety.runtime.spec.compiled import Property
from medvla_safety.runtime.spec.compiler.context import CompileContext
from medvla_safety.runtime.spec.model import (
    ActionProperty,
    AlwaysEnabledProperty,
    InvariantProperty,
    LatchProperty,
    LiveProperty,
    ReachableProperty,
    RecoveryProperty,
    StepProperty,
    TerminatesProperty,
)
from medvla_safety.runtime.spec.yaml_source import PathKey

__all__ = ["compile_properties", "compile_property"]


def compile_properties(ctx: CompileContext) -> tuple[Property, ...]:
    """Every property, ids unique, hazards known."""
    out: list[Property] = []
    seen: set[str] = set()
    for i, raw in enumerate(ctx.model.properties):
        path: PathKey = ("properties", i)
        if raw.id in seen:
            ctx.issue(f"property id {raw.id!r} is used twice", (*path, "id"))
        seen.add(raw.id)
        where = f"property {raw.id!r}"
        common: dict[str, Any] = {
            "id": raw.id,
            "kind": raw.kind,
            "description": raw.description,
            "hazards": tuple(raw.hazards),
            "requirement": raw.requirement,
        }
        for h in raw.hazards:
            if ctx.model.hazards and h not in ctx.model.hazards:
                near = closest(h, ctx.model.hazards)
                ctx.issue(
                    f"unknown hazard {h!r}",
                    (*path, "hazards"),
                    f"did you mean {near!r}?" if near else None,
                )
        prop = compile_property(ctx, raw, path, where, common)
        if prop is not None:
            out.append(prop)
    return tuple(out)


def compile_property(
    ctx: CompileContext, raw: Any, path: PathKey, where: str, common: dict[str, Any]
) -> Property | None:
    """One property's typed parts, by its kind (None when it has problems)."""
    scope = ctx.scope(where, allow_enabled=True)
    if isinstance(raw, InvariantProperty):
        cond = ctx.expr(raw.always, (*path, "always"), scope)
        return (
            None
            if cond is None
            else Property(condition=cond, texts={"always": raw.always}, **common)
        )
    if isinstance(raw, ActionProperty):
        ok = ctx.function_ref(raw.function, (*path, "function"))
        cond = ctx.expr(raw.only_if, (*path, "only_if"), scope)
        if not ok or cond is None:
            return None
        return Property(
            condition=cond,
            function=raw.function,
            texts={"only_if": raw.only_if},
            during_execution=raw.during_execution,
            **common,
        )
    if isinstance(raw, AlwaysEnabledProperty):
        if not ctx.function_ref(raw.function, (*path, "function")):
            return None
        return Property(function=raw.function, **common)
    if isinstance(raw, LatchProperty):
        var = ctx.variables.get(raw.flag)
        if var is None or var.type != BOOL:
            ctx.issue(f"latch flag {raw.flag!r} must be a boolean state variable", (*path, "flag"))
            return None
        oks = [ctx.function_ref(f, (*path, "allowed")) for f in raw.allowed]
        for c in raw.cleared_by:
            if c not in ctx.operator:
                near = closest(c, ctx.operator)
                ctx.issue(
                    f"cleared_by names unknown operator action {c!r}",
                    (*path, "cleared_by"),
                    f"did you mean {near!r}?" if near else None,
                )
                return None
        if not all(oks):
            return None
        return Property(
            flag=raw.flag,
            allowed=tuple(raw.allowed),
            cleared_by=tuple(raw.cleared_by),
            **common,
        )
    if isinstance(raw, LiveProperty):
        fns = tuple(raw.functions or ctx.functions)
        if not all(ctx.function_ref(f, (*path, "functions")) for f in fns):
            return None
        return Property(functions=fns, depth=raw.depth, **common)
    if isinstance(raw, ReachableProperty):
        cond = ctx.expr(raw.goal, (*path, "goal"), scope)
        return (
            None
            if cond is None
            else Property(condition=cond, depth=raw.depth, texts={"goal": raw.goal}, **common)
        )
    if isinstance(raw, TerminatesProperty):
        cond = ctx.expr(raw.terminal, (*path, "terminal"), scope)
        measure = ctx.expr(raw.measure, (*path, "measure"), ctx.scope(where), INT)
        within = ctx.int_bound(raw.within, (*path, "within"))
        if cond is None or measure is None:
            return None
        if measure.type != INT:
            ctx.issue("the termination measure must be an integer", (*path, "measure"))
            return None
        return Property(
            condition=cond,
            measure=measure,
            within=within,
            texts={"terminal": raw.terminal, "measure": raw.measure},
            **common,
        )
    if isinstance(raw, RecoveryProperty):
        ok = ctx.function_ref(raw.function, (*path, "function"))
        cond = ctx.expr(raw.when, (*path, "when"), ctx.scope(where))
        goal = ctx.expr(raw.restores, (*path, "restores"), ctx.scope(where))
        if not ok or cond is None or goal is None:
            return None
        return Property(
            condition=cond,
            restores=goal,
            function=raw.function,
            within=raw.within,
            texts={"when": raw.when, "restores": raw.restores},
            **common,
        )
    assert isinstance(raw, StepProperty)
    if raw.function is not None and not ctx.function_ref(
        raw.function, (*path, "function"), operator_ok=True
    ):
        return None
    cond = ctx.expr(
        raw.relation,
        (*path, "relation"),
        ctx.scope(where, allow_enabled=True, allow_next=True),
    )
    return (
        None
        if cond is None
        else Property(
            condition=cond, function=raw.function, texts={"relation": raw.relation}, **common
        )
    )
