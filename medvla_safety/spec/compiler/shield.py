"""Compiling the shield: low-level command components, heights, thresholds and rules.

Every mistake is a located issue like any other section's: a rule naming a function the spec
does not have, a component, event, deadband or height the shield does not declare (with the
nearest name), a threshold that is not a number (or an expression over constants) in its
range, a height test naming both or neither of ``below`` / ``at_or_above``.
"""

from __future__ import annotations

from collections.abc import Iterable
from types import MappingProxyType

from medvla_safety.errors import closest
from medvla_safety.spec.compiler.context import CompileContext
from medvla_safety.spec.model import ShieldHeightModel
from medvla_safety.spec.shield import PLANE, HeightTest, Shield, ShieldRule
from medvla_safety.spec.yaml_source import PathKey

__all__ = ["compile_shield"]

_AT: PathKey = ("shield",)


def _known(ctx: CompileContext, name: str, pool: Iterable[str], what: str, path: PathKey) -> bool:
    names = list(pool)
    if name in names:
        return True
    near = closest(name, names)
    ctx.issue(
        f"unknown {what} {name!r}",
        path,
        f"did you mean {near!r}?" if near else f"declared: {', '.join(names) or 'none'}",
    )
    return False


def _threshold(
    ctx: CompileContext, raw: object, path: PathKey, *, upper: float | None = None
) -> float | None:
    """A threshold: a number or an expression over constants, >= 0 (and < ``upper``)."""
    value = ctx.bound(raw, path)
    if value is None:
        return None
    if value < 0 or (upper is not None and value >= upper):
        span = f"in [0, {upper:g})" if upper is not None else ">= 0"
        ctx.issue(f"{raw!r} is not a valid threshold: it must be {span}", path)
        return None
    return float(value)


def _height_test(
    ctx: CompileContext, raw: ShieldHeightModel | None, heights: Iterable[str], path: PathKey
) -> HeightTest | None:
    if raw is None:
        return None
    if (raw.below is None) == (raw.at_or_above is None):
        ctx.issue("a height test names exactly one of 'below' and 'at_or_above'", path)
        return None
    below = raw.below is not None
    name = raw.below if raw.below is not None else raw.at_or_above
    assert name is not None
    key = "below" if below else "at_or_above"
    if not _known(ctx, name, heights, "height", (*path, key)):
        return None
    return HeightTest(name, below)


def compile_shield(ctx: CompileContext) -> Shield | None:
    """The spec's shield (None when the spec has no ``shield`` section)."""
    raw = ctx.model.shield
    if raw is None:
        return None
    command = tuple(raw.command)
    for i, name in enumerate(command):
        if name in command[:i]:
            ctx.issue(f"command component {name!r} is declared twice", (*_AT, "command", i))
    _known(ctx, raw.vertical, command, "command component", (*_AT, "vertical"))
    for i, name in enumerate(raw.events):
        _known(ctx, name, command, "command component", (*_AT, "events", i))
    events = tuple(raw.events)
    threshold = _threshold(ctx, raw.event_threshold, (*_AT, "event_threshold"), upper=1.0)
    continuous = [c for c in command if c not in events]
    deadband: dict[str, float] = {}
    if isinstance(raw.deadband, dict):
        for name, bound in raw.deadband.items():
            path: PathKey = (*_AT, "deadband", name)
            if name in events:
                ctx.issue(f"{name!r} is an event: it has a threshold, not a deadband", path)
            elif _known(ctx, name, continuous, "command component", path):
                value = _threshold(ctx, bound, path)
                if value is not None:
                    deadband[name] = value
        deadband = {c: deadband.get(c, 0.0) for c in continuous}
    else:
        value = _threshold(ctx, raw.deadband, (*_AT, "deadband"))
        deadband = {c: value or 0.0 for c in continuous}
    heights: dict[str, float] = {}
    for name, bound in raw.heights.items():
        level = ctx.bound(bound, (*_AT, "heights", name))
        if level is not None:
            heights[name] = float(level)
    if PLANE not in raw.heights:
        ctx.issue(
            f"the shield's heights must name {PLANE} (the electrode plane)",
            (*_AT, "heights"),
        )
    rules: list[ShieldRule] = []
    for i, rule in enumerate(raw.rules):
        at: PathKey = (*_AT, "rules", i)
        if rule.function is not None:
            ctx.function_ref(rule.function, (*at, "function"))
        elif rule.continues:
            ctx.issue("a rule that continues a function must name it", (*at, "continues"))
        for k, name in enumerate(rule.components):
            _known(ctx, name, command, "command component", (*at, "components", k))
        if (rule.dz is not None or rule.tip_after is not None) and (
            raw.vertical not in rule.components
        ):
            ctx.issue(
                f"'dz' and 'tip_after' read the vertical component {raw.vertical!r}: "
                "the rule must claim it",
                at,
            )
        before = _height_test(ctx, rule.tip_before, raw.heights, (*at, "tip_before"))
        after = _height_test(ctx, rule.tip_after, raw.heights, (*at, "tip_after"))
        rules.append(
            ShieldRule(
                rule.function,
                tuple(rule.components),
                rule.dz,
                before,
                after,
                rule.exclusive,
                rule.continues,
                (rule.reason or "").strip(),
            )
        )
    return Shield(
        command,
        raw.vertical,
        events,
        threshold if threshold is not None else 0.5,
        MappingProxyType(deadband),
        MappingProxyType(heights),
        tuple(rules),
    )
