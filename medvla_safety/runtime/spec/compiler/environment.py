"""Compiling the environment rules and the assumptions they and the perception bounds make."""

from __future__ import annotations

from medvla_safety.runtime.expr.check import state_vars
from medvla_safety.runtime.expr.nodes import (
    BOOL,
    INT,
    REAL,
    Abs,
    Arith,
    Cmp,
    Expr,
    Implies,
    Lit,
    Var,
)
from medvla_safety.runtime.expr.text import to_text
from medvla_safety.runtime.spec.compiled import Assumption, EnvRule
from medvla_safety.runtime.spec.compiler.context import CompileContext
from medvla_safety.runtime.spec.yaml_source import PathKey

__all__ = ["compile_environment"]


def compile_environment(ctx: CompileContext) -> tuple[tuple[EnvRule, ...], tuple[Assumption, ...]]:
    """The environment rules, and the assumptions (perception bounds, state-only rules)."""
    rules: list[EnvRule] = []
    assumptions: list[Assumption] = []
    for v in ctx.variables.values():
        if v.measures is None or v.error_bound is None:
            continue
        target = ctx.variables[v.measures]
        err = Arith(
            "-",
            Var(v.name, type=v.type),
            Var(target.name, type=target.type),
            type=REAL if REAL in (v.type, target.type) else INT,
        )
        body: Expr = Cmp("<=", Abs(err, type=err.type), Lit(v.error_bound, type=REAL), type=BOOL)
        if v.valid_when is not None:
            body = Implies(v.valid_when, body, type=BOOL)
        assumptions.append(
            Assumption(f"perception:{v.name}", body, to_text(body), f"state.{v.name}.error_bound")
        )
    seen: set[str] = set()
    for i, raw in enumerate(ctx.model.environment):
        path: PathKey = ("environment", i, "rule")
        if raw.id in seen:
            ctx.issue(f"environment rule id {raw.id!r} is used twice", ("environment", i))
        seen.add(raw.id)
        typed = ctx.expr(raw.rule, path, ctx.scope(f"environment rule {raw.id!r}", allow_next=True))
        if typed is None:
            continue
        reads = state_vars(typed)
        bad = sorted(n for n, nxt in reads if nxt and ctx.variables[n].kind == "controlled")
        if bad:
            ctx.issue(
                f"environment rule {raw.id!r} constrains next({bad[0]}), a controlled "
                "variable; controlled variables change only by function effects",
                path,
            )
            continue
        transition = any(nxt for _, nxt in reads)
        rules.append(EnvRule(raw.id, raw.description, typed, raw.rule.strip(), transition))
        if not transition:
            assumptions.append(
                Assumption(f"env:{raw.id}", typed, raw.rule.strip(), f"environment[{i}]")
            )
    return tuple(rules), tuple(assumptions)
