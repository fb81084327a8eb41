"""Compiling the time base (the ``time:`` section) and checking the properties that use it."""

from __future__ import annotations

from fractions import Fraction
from types import MappingProxyType

from medvla_safety.errors import closest
from medvla_safety.runtime.expr.check import state_vars
from medvla_safety.runtime.spec.compiled import Property, Timing
from medvla_safety.runtime.spec.compiler.context import CompileContext
from medvla_safety.runtime.spec.yaml_source import PathKey

__all__ = ["check_during_execution", "compile_timing"]


def _seconds(
    ctx: CompileContext, raw: object, path: PathKey, what: str, *, positive: bool
) -> Fraction | None:
    value = ctx.bound(raw, path)
    if value is None:
        return None
    if value < 0 or (positive and value == 0):
        ctx.issue(f"{what} must be {'positive' if positive else 'at least 0'}", path)
        return None
    return Fraction(value)


def compile_timing(ctx: CompileContext) -> Timing | None:
    """The ``time:`` section as exact values (None when the spec has none)."""
    raw = ctx.model.time
    if raw is None:
        return None
    base: PathKey = ("time",)
    age = _seconds(
        ctx, raw.max_state_age_s, (*base, "max_state_age_s"), "max_state_age_s", positive=True
    )
    skew = _seconds(
        ctx, raw.max_clock_skew_s, (*base, "max_clock_skew_s"), "max_clock_skew_s", positive=False
    )
    drift: dict[str, Fraction] = {}
    for name, rate in raw.drift_per_s.items():
        path: PathKey = (*base, "drift_per_s", name)
        var = ctx.variables.get(name)
        if var is None:
            near = closest(name, [n for n, v in ctx.variables.items() if v.kind == "hidden"])
            ctx.issue(
                f"drift_per_s names unknown variable {name!r}",
                path,
                f"did you mean {near!r}?" if near else None,
            )
            continue
        if var.kind != "hidden" or not var.type.numeric:
            ctx.issue(
                f"drift_per_s: {name!r} must be a hidden number (it is {var.kind} {var.type})",
                path,
                "observed variables are measured again each cycle; only the hidden truth "
                "drifts unseen",
            )
            continue
        value = _seconds(ctx, rate, path, f"the drift rate of {name!r}", positive=False)
        if value is not None:
            drift[name] = value
    durations: dict[str, Fraction] = {}
    for fn, seconds in raw.duration_s.items():
        path = (*base, "duration_s", fn)
        if not ctx.function_ref(fn, path):
            continue
        value = _seconds(ctx, seconds, path, f"the duration of {fn}", positive=False)
        if value is not None:
            durations[fn] = value
    if age is None or skew is None:
        return None
    return Timing(age, skew, MappingProxyType(drift), MappingProxyType(durations))


def check_during_execution(
    ctx: CompileContext, properties: tuple[Property, ...], timing: Timing | None
) -> None:
    """Every ``during_execution`` property has what its proof needs from the time base.

    Its function needs a duration, and every hidden variable its condition reads a drift rate
    (0 when it cannot change): a hidden variable without one would be silently constant.
    """
    index = {raw.id: i for i, raw in enumerate(ctx.model.properties)}
    for prop in properties:
        if not prop.during_execution:
            continue
        path: PathKey = ("properties", index[prop.id], "during_execution")
        if ctx.model.time is None:
            ctx.issue(
                f"property {prop.id!r} is proved during execution but the spec has no "
                "time: section",
                path,
                "add time: {max_state_age_s, max_clock_skew_s, drift_per_s, duration_s}",
            )
            continue
        if timing is None:
            continue  # the time section has its own problems, reported there
        assert prop.function is not None and prop.condition is not None
        if prop.function not in timing.duration_s:
            ctx.issue(
                f"property {prop.id!r} is proved during the execution of {prop.function}, "
                "which has no duration",
                path,
                f"add time.duration_s.{prop.function}: <seconds>",
            )
        hidden = sorted(
            {n for n, _ in state_vars(prop.condition) if ctx.variables[n].kind == "hidden"}
        )
        for name in hidden:
            if name not in timing.drift_per_s:
                ctx.issue(
                    f"property {prop.id!r} reads hidden variable {name!r} during execution, "
                    "but it has no drift rate",
                    path,
                    f"add time.drift_per_s.{name}: <per second> (0 if it cannot change)",
                )
