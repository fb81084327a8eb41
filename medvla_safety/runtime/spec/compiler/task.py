"""Compiling the task: halt function, goal, reset action, instructions and fault vocabulary."""

from __future__ import annotations

from collections.abc import Sequence
from types import MappingProxyType

from medvla_safety.errors import closest
from medvla_safety.runtime.spec.compiled import Property
from medvla_safety.runtime.spec.compiler.context import CompileContext
from medvla_safety.runtime.spec.task import Task

__all__ = ["compile_task"]

RESET_DEFAULT = "reset"
"""The operator action a reset applies when ``task.reset`` is not declared (if it exists)."""


def compile_task(ctx: CompileContext, properties: Sequence[Property] = ()) -> Task:
    """The task: halt and goal must be functions; faults and image variables name observed ones.

    The reset action (``task.reset``, else the operator action named ``reset`` if any) must be
    an operator action, and every latch must be cleared only by it: ``Gate.reset`` applies
    that one action and no other, so a latch ``cleared_by`` another would be proved cleared by
    an action the gate never applies.
    """
    raw = ctx.model.task
    ctx.function_ref(raw.halt, ("task", "halt"))
    ctx.function_ref(raw.goal, ("task", "goal"))
    faults: dict[str, frozenset[str]] = {}
    for kind, names in raw.faults.items():
        for i, name in enumerate(names):
            var = ctx.variables.get(name)
            if var is None:
                near = closest(name, ctx.variables)
                ctx.issue(
                    f"fault {kind!r} affects unknown variable {name!r}",
                    ("task", "faults", kind, i),
                    f"did you mean {near!r}?" if near else None,
                )
            elif var.kind != "observed":
                ctx.issue(
                    f"fault {kind!r} affects {var.kind} variable {name!r}",
                    ("task", "faults", kind, i),
                    "faults change what the plant measures: name observed variables",
                )
        faults[kind] = frozenset(names)
    reset = _reset_action(ctx, properties)
    return Task(
        raw.halt,
        raw.goal,
        tuple(s.strip() for s in raw.instructions),
        MappingProxyType(faults),
        reset=reset,
        image_variables=_image_variables(ctx),
        expert=raw.expert,
    )


def _image_variables(ctx: CompileContext) -> tuple[str, ...]:
    """``task.image_variables``: observed variables, each named once."""
    names = ctx.model.task.image_variables
    for i, name in enumerate(names):
        where = ("task", "image_variables", i)
        var = ctx.variables.get(name)
        if var is None:
            near = closest(name, ctx.variables)
            ctx.issue(
                f"image variable {name!r} is not a state variable",
                where,
                f"did you mean {near!r}?" if near else "name an observed state variable",
            )
        elif var.kind != "observed":
            ctx.issue(
                f"image variable {name!r} is a {var.kind} variable",
                where,
                "a model reads measured quantities from the images: name observed variables",
            )
        elif name in names[:i]:
            ctx.issue(f"image variable {name!r} is named twice", where, "name it once")
    return tuple(names)


def _reset_action(ctx: CompileContext, properties: Sequence[Property]) -> str | None:
    """The operator action ``Gate.reset`` applies; a latch cleared by another is an issue."""
    declared = ctx.model.task.reset
    if declared is not None:
        if declared not in ctx.operator:
            near = closest(declared, ctx.operator)
            ctx.issue(
                f"task.reset names unknown operator action {declared!r}",
                ("task", "reset"),
                f"did you mean {near!r}?"
                if near
                else "declare it under 'operator:' (the action an operator reset applies)",
            )
            return None
        reset: str | None = declared
    else:
        reset = RESET_DEFAULT if RESET_DEFAULT in ctx.operator else None
    index = {raw.id: i for i, raw in enumerate(ctx.model.properties)}
    for prop in properties:
        if prop.kind != "latch":
            continue
        for j, action in enumerate(prop.cleared_by):
            if action == reset:
                continue
            applied = (
                f"Gate.reset applies operator action {reset!r}"
                if reset is not None
                else "Gate.reset applies no operator action (the spec declares no task.reset "
                "and has no operator action named 'reset')"
            )
            ctx.issue(
                f"latch {prop.id!r} is cleared by operator action {action!r}, which the gate "
                f"never applies: {applied}",
                ("properties", index[prop.id], "cleared_by", j),
                f"declare 'task: {{reset: {action}}}' so that Gate.reset applies it, or clear "
                f"the latch with {reset!r}"
                if reset is not None
                else f"declare 'task: {{reset: {action}}}' so that Gate.reset applies it",
            )
    return reset
