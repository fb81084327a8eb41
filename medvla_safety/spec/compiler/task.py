"""Compiling the task: halt function, goal, instructions and fault vocabulary."""

from __future__ import annotations

from types import MappingProxyType

from medvla_safety.errors import closest
from medvla_safety.spec.compiler.context import CompileContext
from medvla_safety.spec.task import Task

__all__ = ["compile_task"]


def compile_task(ctx: CompileContext) -> Task:
    """The task: halt and goal must be functions, faults must name observed variables."""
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
    return Task(
        raw.halt, raw.goal, tuple(s.strip() for s in raw.instructions), MappingProxyType(faults)
    )
