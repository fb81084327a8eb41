"""Compiling the shield: low-level command components, heights, thresholds and rules.

Every mistake is a located issue like any other section's: a rule naming a function the spec
does not have, a component, event, deadband or height the shield does not declare (with the
nearest name), a threshold that is not a number (or an expression over constants) in its
range, a height test naming both or neither of ``below`` / ``at_or_above``.

A ``continues`` rule admits the rest of a function the gate allowed, command by command, so it
must say how each continuing command is judged, and the compiler makes the proofs cover it:
its ``requires`` (over gate-visible variables) is checked on the state measured before every
continuing command, within the function's execution window (``time.duration_s``, which the
``during_execution`` proofs assume). The compiler splits each action property of the function
into its conjuncts: those over hidden variables are what the ``during_execution`` proof carries
over the window (so such a property must be ``during_execution``), the gate-visible ones must
follow from ``requires``, which the derived invariant ``shield-continues-FUNCTION`` states and
the prover proves like any property. A conjunct mixing hidden and gate-visible variables cannot
be carried either way and is an error.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from types import MappingProxyType

from medvla_safety.errors import closest
from medvla_safety.runtime.expr.nodes import BOOL, And, Expr, Implies, Lit
from medvla_safety.runtime.expr.reference import conjuncts, reads
from medvla_safety.runtime.expr.text import to_text
from medvla_safety.runtime.spec.compiled import Property, Timing
from medvla_safety.runtime.spec.compiler.context import CompileContext
from medvla_safety.runtime.spec.model import (
    ShieldHeightModel,
    ShieldModel,
    ShieldRequirementModel,
    ShieldRuleModel,
)
from medvla_safety.runtime.spec.shield import PLANE, HeightTest, Shield, ShieldRule
from medvla_safety.runtime.spec.yaml_source import PathKey

__all__ = ["compile_shield", "continuation_property"]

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


def _order(
    ctx: CompileContext, raw: Sequence[str] | None, command: tuple[str, ...]
) -> tuple[str, ...]:
    """The plant's execution order: every command component once (default: the command's)."""
    if raw is None:
        return command
    ok = True
    for i, name in enumerate(raw):
        path: PathKey = (*_AT, "order", i)
        if not _known(ctx, name, command, "command component", path):
            ok = False
        elif name in raw[:i]:
            ctx.issue(f"command component {name!r} is ordered twice", path)
            ok = False
    missing = [c for c in command if c not in raw]
    if missing:
        ctx.issue(
            f"the execution order leaves out {missing}: the plant executes every component, so "
            "the shield must know when",
            (*_AT, "order"),
            "list every component of 'command' once, in the order the plant executes them",
        )
        ok = False
    return tuple(raw) if ok else command


def continuation_property(
    ctx: CompileContext,
    function: str,
    requires: Expr,
    requires_text: str,
    properties: Sequence[Property],
    path: PathKey,
) -> Property | None:
    """The invariant a ``continues`` rule of ``function`` must satisfy (None on a problem).

    ``requires implies V``, where V is every gate-visible conjunct of ``function``'s action
    properties; the hidden conjuncts are what their ``during_execution`` proof carries.
    """
    hidden = {n for n, v in ctx.variables.items() if v.kind == "hidden"}
    visible: list[Expr] = []
    hazards: list[str] = []
    ids: list[str] = []
    ok = True
    for prop in properties:
        if prop.kind != "action" or prop.function != function or prop.condition is None:
            continue
        ids.append(prop.id)
        hazards += [h for h in prop.hazards if h not in hazards]
        for node, _ in conjuncts(prop.condition):
            names = set(reads(node))
            if not names & hidden:
                if not any(node == seen for seen in visible):
                    visible.append(node)
                continue
            if names - hidden:
                ctx.issue(
                    f"property {prop.id!r} has a conjunct that reads hidden and gate-visible "
                    f"variables ({to_text(node)}): a continuation of {function} can carry it "
                    "neither by its window nor by its 'requires'",
                    path,
                    "split it into conjuncts over hidden and over gate-visible variables",
                )
                ok = False
            elif not prop.during_execution:
                ctx.issue(
                    f"property {prop.id!r} reads hidden variables but is not during_execution: "
                    f"nothing proves it for a continuation of {function}",
                    path,
                    "set during_execution: true on it (the window of the time section)",
                )
                ok = False
    if not ok:
        return None
    pid = f"shield-continues-{function}"
    if any(p.id == pid for p in properties):
        ctx.issue(f"property id {pid!r} is the shield's own (its continues rule)", path)
        return None
    goal: Expr = Lit(True, type=BOOL)
    if len(visible) == 1:
        goal = visible[0]
    elif visible:
        goal = And(tuple(visible), type=BOOL)
    text = " and ".join(to_text(n) for n in visible) or "true"
    return Property(
        id=pid,
        kind="invariant",
        hazards=tuple(hazards),
        requirement=(
            f"Each command that continues {function} (the shield's continues rule) is judged "
            f"by a condition that implies the gate-visible part of {', '.join(ids) or 'none'}."
        ),
        description="derived by the compiler from the shield's continues rule",
        condition=Implies(requires, goal, type=BOOL),
        texts={"always": f"({requires_text}) implies ({text})"},
    )


def _coverage(ctx: CompileContext, rules: Sequence[ShieldRuleModel]) -> None:
    """Every function the policy may need is one some rule starts; a continuation has a start.

    A low-level command reaches the gate only as a function some rule maps it to, so a function
    no rule starts can never be issued under the shield: its recovery and availability
    properties (``camera-recovers``, ``insert-available``...), proved over functions, would not
    hold for the shielded policy. Only the halt function (``task.halt``) is exempt: the halt
    protocol issues it, not a command. A ``continues`` rule admits only the rest of a function
    the gate allowed on an earlier command, so without a rule that starts that function it
    admits nothing, and the function's later commands are refused.
    """
    started = {r.function for r in rules if r.function is not None and not r.continues}
    for i, rule in enumerate(rules):
        if rule.continues and rule.function is not None and rule.function not in started:
            ctx.issue(
                f"the rule continues {rule.function}, but no rule starts it: a continuation "
                "admits only the rest of a function the gate allowed on an earlier command",
                (*_AT, "rules", i, "continues"),
                f"add a rule (without 'continues') that maps a command to {rule.function}",
            )
    if any(f not in ctx.functions for f in started):
        return  # a misspelt function is its own located issue; the coverage follows its fix
    halt = ctx.model.task.halt
    missing = [f for f in ctx.functions if f != halt and f not in started]
    if missing:
        ctx.issue(
            f"no shield rule starts {', '.join(missing)}: under the shield no command can issue "
            f"{'it' if len(missing) == 1 else 'them'}, so the proofs that need "
            f"{'it' if len(missing) == 1 else 'them'} (recovery, availability) do not hold "
            "for the shielded policy",
            (*_AT, "rules"),
            "add a rule (without 'continues') mapping the command components that do it to "
            "each; only the halt function (task.halt) needs none",
        )


def _requirements(
    ctx: CompileContext, shield: Shield, raw: Sequence[ShieldRequirementModel]
) -> None:
    """Each requirement of the mapping, checked on the compiled rules (every problem located).

    A requirement names a command at a tip height (and the function in progress) and what the
    shield must make of it; the compiler classifies the command with the rules
    (:meth:`Shield.classify`, what the shielded runner calls) and refuses a shield that does
    otherwise. They are checked only on a shield without other problems.
    """
    clean = not ctx.issues
    seen: set[str] = set()
    for i, req in enumerate(raw):
        at: PathKey = (*_AT, "requirements", i)
        ok = True
        if req.id in seen:
            ctx.issue(f"shield requirement id {req.id!r} is used twice", (*at, "id"))
        seen.add(req.id)
        for h in req.hazards:
            if ctx.model.hazards and h not in ctx.model.hazards:
                near = closest(h, ctx.model.hazards)
                ctx.issue(
                    f"unknown hazard {h!r}",
                    (*at, "hazards"),
                    f"did you mean {near!r}?" if near else None,
                )
        tip = ctx.bound(req.tip_um, (*at, "tip_um"))
        values: dict[str, float] = {}
        for name, bound in req.command.items():
            if not _known(ctx, name, shield.command, "command component", (*at, "command", name)):
                ok = False
                continue
            value = ctx.bound(bound, (*at, "command", name))
            if value is None:
                ok = False
            else:
                values[name] = float(value)
        if req.in_progress is not None and not ctx.function_ref(
            req.in_progress, (*at, "in_progress")
        ):
            ok = False
        expect = req.expect
        if isinstance(expect, list):
            for k, name in enumerate(expect):
                if not ctx.function_ref(name, (*at, "expect", k)):
                    ok = False
        if not (ok and clean and tip is not None):
            continue
        matches = shield.classify(values, float(tip), req.in_progress)
        got: list[str] | str
        if not matches:
            got = "nothing"
        elif any(m.function is None for m in matches):
            got = "refused"
        else:
            got = [m.function for m in matches if m.function is not None]
        if got == expect:
            continue
        said = "; ".join(
            f"{m.function or 'refused'}{' (continued)' if m.continued else ''} on "
            f"{', '.join(m.components) or 'the command'}{': ' + m.reason if m.reason else ''}"
            for m in matches
        )
        ctx.issue(
            f"shield requirement {req.id!r} is broken: the rules make {got} of "
            f"{dict(values)} at tip {float(tip):g} um"
            f"{f' with {req.in_progress} in progress' if req.in_progress else ''}, "
            f"it requires {expect} ({req.description.strip()})",
            at,
            f"the rules decided: {said or 'no component is a command'}",
        )


def _deadbands(
    ctx: CompileContext, raw: ShieldModel, continuous: Sequence[str], events: Sequence[str]
) -> dict[str, float]:
    """The deadband of each continuous command component (one figure, or one per component)."""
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
    return deadband


def _rule(
    ctx: CompileContext,
    raw: ShieldModel,
    rule: ShieldRuleModel,
    at: PathKey,
    timing: Timing | None,
    properties: Sequence[Property],
    derived: list[Property],
) -> ShieldRule:
    """One shield rule, checked; a ``continues`` rule adds its invariant to ``derived``."""
    if rule.function is not None:
        ctx.function_ref(rule.function, (*at, "function"))
    elif rule.continues:
        ctx.issue("a rule that continues a function must name it", (*at, "continues"))
    for k, name in enumerate(rule.components):
        _known(ctx, name, tuple(raw.command), "command component", (*at, "components", k))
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
    requires: Expr | None = None
    window: float | None = None
    if rule.requires is not None and not rule.continues:
        ctx.issue("only a rule that continues a function has 'requires'", (*at, "requires"))
    if rule.continues and rule.function is not None:
        if rule.requires is None:
            ctx.issue(
                f"a rule that continues {rule.function} must say what each continuing "
                "command is judged by ('requires')",
                (*at, "continues"),
                "e.g. requires: vision_ready and range_initialized",
            )
        else:
            scope = ctx.scope(f"the shield's continuation of {rule.function!r}", allow_hidden=False)
            requires = ctx.expr(rule.requires, (*at, "requires"), scope)
        duration = None if timing is None else timing.duration_s.get(rule.function)
        if duration is None:
            ctx.issue(
                f"a rule that continues {rule.function} needs its execution window: "
                f"time.duration_s.{rule.function}",
                (*at, "continues"),
                "the during_execution proofs assume it; the shield enforces it",
            )
        else:
            window = float(duration)
        if requires is not None:
            prop = continuation_property(
                ctx, rule.function, requires, rule.requires or "", properties, at
            )
            if prop is not None and all(p.id != prop.id for p in derived):
                derived.append(prop)
    return ShieldRule(
        rule.function,
        tuple(rule.components),
        rule.dz,
        before,
        after,
        rule.exclusive,
        rule.continues,
        (rule.reason or "").strip(),
        requires,
        (rule.requires or "").strip(),
        window,
    )


def compile_shield(
    ctx: CompileContext,
    timing: Timing | None = None,
    properties: Sequence[Property] = (),
) -> tuple[Shield | None, tuple[Property, ...]]:
    """The spec's shield (None when the spec has no ``shield`` section), and its invariants.

    Args:
        ctx: The compile context.
        timing: The spec's time section (a ``continues`` rule's window is its duration).
        properties: The spec's properties (a ``continues`` rule must carry its function's).

    Returns:
        The shield and the invariants its ``continues`` rules add to the spec's properties.
    """
    raw = ctx.model.shield
    if raw is None:
        return None, ()
    derived: list[Property] = []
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
    deadband = _deadbands(ctx, raw, continuous, events)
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
        rules.append(_rule(ctx, raw, rule, (*_AT, "rules", i), timing, properties, derived))
    _coverage(ctx, raw.rules)
    shield = Shield(
        command,
        raw.vertical,
        events,
        threshold if threshold is not None else 0.5,
        MappingProxyType(deadband),
        MappingProxyType(heights),
        tuple(rules),
        _order(ctx, raw.order, command),
    )
    _requirements(ctx, shield, raw.requirements)
    return shield, tuple(derived)
