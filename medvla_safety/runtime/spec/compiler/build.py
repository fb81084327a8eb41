"""The compiler's entry point: :func:`compile_spec` runs every section over one context."""

from __future__ import annotations

from medvla_safety.errors import SpecError
from medvla_safety.runtime.spec.compiled import Spec
from medvla_safety.runtime.spec.compiler.actions import compile_actions
from medvla_safety.runtime.spec.compiler.consistency import check_drift_consistency
from medvla_safety.runtime.spec.compiler.context import CompileContext
from medvla_safety.runtime.spec.compiler.environment import compile_environment
from medvla_safety.runtime.spec.compiler.properties import compile_properties
from medvla_safety.runtime.spec.compiler.shield import compile_shield
from medvla_safety.runtime.spec.compiler.state import (
    compile_constants,
    compile_definitions,
    compile_init,
    compile_variables,
)
from medvla_safety.runtime.spec.compiler.task import compile_task
from medvla_safety.runtime.spec.compiler.timing import check_during_execution, compile_timing
from medvla_safety.runtime.spec.model import SpecModel
from medvla_safety.runtime.spec.yaml_source import Located

__all__ = ["build", "compile_spec"]


def build(ctx: CompileContext) -> Spec:
    """Compile every section in order; raise with every problem found."""
    compile_constants(ctx)
    compile_variables(ctx)
    compile_definitions(ctx)
    ctx.functions = compile_actions(ctx, "functions", is_operator=False)
    ctx.operator = compile_actions(ctx, "operator", is_operator=True)
    init = compile_init(ctx)
    environment, assumptions = compile_environment(ctx)
    properties = compile_properties(ctx)
    task = compile_task(ctx, properties)
    timing = compile_timing(ctx)
    check_during_execution(ctx, properties, timing)
    check_drift_consistency(ctx, environment, timing)  # one set of assumptions (issue 21)
    shield, derived = compile_shield(ctx, timing, properties)
    properties = (*properties, *derived)
    if ctx.issues:
        raise SpecError(ctx.issues)
    return Spec(
        ctx.model,
        ctx.located.file if ctx.located else None,
        ctx.constants,
        ctx.variables,
        ctx.definitions,
        ctx.functions,
        ctx.operator,
        init,
        environment,
        assumptions,
        properties,
        task,
        ctx.located.numerals if ctx.located else None,
        timing=timing,
        shield=shield,
    )


def compile_spec(model: SpecModel, located: Located | None = None) -> Spec:
    """Check every expression of ``model`` and build the :class:`Spec`.

    Raises:
        SpecError: With every problem found, each located in the file when ``located`` is given.
    """
    return build(CompileContext(model, located))
