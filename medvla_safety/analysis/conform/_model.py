"""The proved system's steps, as trace validation replays them: guards, effects, the environment.

Expressions are evaluated with :func:`medvla_safety.runtime.expr.reference.evaluate` (exact
rationals), sharing no code with the gate's compiled guards or its run monitor.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Final

from medvla_safety.runtime.expr.check import state_vars
from medvla_safety.runtime.expr.nodes import Expr, Kind, Lit
from medvla_safety.runtime.expr.reference import evaluate, exact, explain
from medvla_safety.runtime.expr.text import to_text
from medvla_safety.runtime.spec.compiled import Function, Spec, Variable

DEFAULT_AGE: Final = Fraction(5)
DEFAULT_FUTURE: Final = Fraction(1, 2)
UNUSABLE_CHECKS: Final = frozenset({"state", "assumption", "internal"})
"""A rejection with one of these checks means the gate judged the state unusable."""


def declared_reset(spec: Spec) -> Function | None:
    """The operator action a reset applies, as the spec declares it.

    Where the spec's task declares it (``task.reset``, the operator action
    :meth:`~medvla_safety.runtime.gate.Gate.reset` applies; None: none), that one. For a task
    without
    the declaration: the one operator action the latch properties say clears their latch
    (``cleared_by``), ``reset`` when it is among several; else an operator action named
    ``reset``; else None.
    """
    if hasattr(spec.task, "reset"):
        named = spec.task.reset
        return spec.operator.get(named) if isinstance(named, str) else None
    cleared: list[str] = []
    for p in spec.properties:
        if p.kind == "latch":
            cleared += [c for c in p.cleared_by if c not in cleared]
    if len(cleared) == 1 and cleared[0] in spec.operator:
        return spec.operator[cleared[0]]
    if "reset" in spec.operator and (not cleared or "reset" in cleared):
        return spec.operator["reset"]
    return None


# ---- values ------------------------------------------------------------------------------


def show(value: object) -> str:
    if isinstance(value, Fraction):
        return repr(float(value))  # a real: as the float a log holds
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def is_num(value: object) -> bool:
    return type(value) in (int, float) and (type(value) is int or math.isfinite(value))  # type: ignore[arg-type]


def domain_problem(var: Variable, value: object) -> str | None:
    """Why ``value`` is not a value of ``var``'s type and domain, else None."""
    kind = var.type.kind
    if kind is Kind.BOOL:
        return None if type(value) is bool else "not a bool"
    if kind is Kind.ENUM:
        if type(value) is not str or value not in var.type.members:
            return f"not one of {{{', '.join(var.type.members)}}}"
        return None
    if kind is Kind.INT and type(value) is not int:
        return "not an int"
    if kind is Kind.REAL and not is_num(value):
        return "not a finite number"
    x = exact(value)
    assert not isinstance(x, bool | str)
    if (var.lo is not None and x < var.lo) or (var.hi is not None and x > var.hi):
        return f"outside [{show(var.lo)}, {show(var.hi)}]"
    return None


def same(logged: object, expected: object) -> bool:
    """The logged value is the exact value (or, for a real, the float nearest it)."""
    if isinstance(expected, bool) or isinstance(logged, bool):
        return type(logged) is bool and logged is expected
    if isinstance(expected, str) or isinstance(logged, str):
        return type(logged) is str and logged == expected
    if not is_num(logged):
        return False
    x = exact(logged)
    if not isinstance(expected, int | float | Fraction):
        return False
    e = Fraction(expected)
    return x == e or x == Fraction(float(e))


@dataclass(frozen=True)
class Allowed:
    """The values a nondeterministic effect allows a controlled variable next."""

    text: str
    holds: Callable[[object], bool]


UNKNOWN_VALUE = object()
"""A controlled value the log does not let conform know (adopted from the next state)."""


def known(value: object) -> bool:
    """Whether a tracked value is known (not unknown, nor a set an effect allows)."""
    return value is not UNKNOWN_VALUE and not isinstance(value, Allowed)


@dataclass
class RunState:
    """The model of the run, kept while the log is read."""

    ctrl: dict[str, object]  # exact values, Allowed, or UNKNOWN_VALUE
    mid: dict[str, object] | None = None  # exact values of the state after the last action
    last: dict[str, object] | None = None  # the last usable decision state (for resets)
    latched: bool = False
    last_exec: tuple[str, Fraction, int] | None = None  # function, decision time, line
    finished: Fraction | None = None  # when the plant reported last_exec done (a completion)
    in_progress: tuple[str, Fraction, int] | None = None  # function, decision time, seq
    last_time: Fraction | None = None
    last_ts: Fraction | None = None
    opened: object = None  # the writing gate's first sequence number (schema 2)


class Diverged(Exception):
    def __init__(self, rule: str, expected: str, found: str) -> None:
        super().__init__(rule)
        self.rule, self.expected, self.found = rule, expected, found


# ---- the checker -------------------------------------------------------------------------


class StepChecker:
    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.visible = frozenset(v.name for v in spec.gate_variables)
        self.controlled = tuple(v.name for v in spec.variables.values() if v.kind == "controlled")
        self.observed = tuple(v.name for v in spec.variables.values() if v.kind == "observed")
        self.initial: dict[str, object] = {
            n: exact(spec.variables[n].initial)
            for n in self.controlled
            if spec.variables[n].initial is not None
        }
        timing = spec.timing
        self.max_age = DEFAULT_AGE if timing is None else timing.max_state_age_s
        self.skew = DEFAULT_FUTURE if timing is None else timing.max_clock_skew_s
        self.duration: Mapping[str, Fraction] = {} if timing is None else timing.duration_s
        self.halt = spec.task.halt
        halt_guard = spec.functions[self.halt].guard
        self.halt_always = isinstance(halt_guard, Lit) and halt_guard.value is True
        self.reset_action = declared_reset(spec)

        def visible_only(expr: Expr) -> bool:
            return {n for n, _ in state_vars(expr)} <= self.visible

        self.state_rules = tuple(a for a in spec.assumptions if visible_only(a.expr))
        self.transitions = tuple(
            (r, frozenset(n for n, nxt in state_vars(r.expr) if not nxt))
            for r in spec.environment
            if r.transition and visible_only(r.expr)
        )
        self.invariants = tuple(
            p
            for p in spec.properties
            if p.kind == "invariant" and p.condition is not None and visible_only(p.condition)
        )
        self.only_if = tuple(
            p
            for p in spec.properties
            if p.kind == "action"
            and p.condition is not None
            and not p.during_execution
            and visible_only(p.condition)
        )
        self.latches = tuple(
            p for p in spec.properties if p.kind == "latch" and p.flag in self.visible
        )
        self.continues: dict[str, Expr | None] = {}
        if spec.shield is not None:
            for rule in spec.shield.rules:
                if rule.continues and rule.function is not None:
                    self.continues[rule.function] = rule.requires

    # -- the state -------------------------------------------------------------------------
    def shape(self, state: object) -> tuple[dict[str, object] | None, str]:
        """The state's exact values (no timestamp) when it is a valid state, else why not."""
        if not isinstance(state, dict):
            return None, f"a state that is not a mapping ({show(state)})"
        names = set(self.observed) | set(self.controlled)
        extra = sorted(set(state) - names - {"timestamp"})
        if extra:
            return None, f"a state with fields the spec does not declare: {extra}"
        missing = [n for n in (*self.observed, *self.controlled) if n not in state]
        if missing:
            return None, f"a state without {missing}"
        if not is_num(state.get("timestamp")):
            return None, f"a state without a numeric timestamp ({show(state.get('timestamp'))})"
        out: dict[str, object] = {}
        for n in names:
            problem = domain_problem(self.spec.variables[n], state[n])
            if problem is not None:
                return None, f"{n} = {show(state[n])}: {problem}"
            out[n] = exact(state[n])
        return out, ""

    def compare(
        self, run: RunState, state: Mapping[str, object], *, adopt: bool
    ) -> tuple[str, str] | None:
        """(expected, found) when the state's controlled values are not the run's, else None.

        With ``adopt``, a matching state's values become the run's (a value left pending by
        a nondeterministic effect, or unknown, is known from then on).
        """
        for n in self.controlled:
            want, got = run.ctrl.get(n, UNKNOWN_VALUE), state[n]
            if want is UNKNOWN_VALUE:
                continue
            if isinstance(want, Allowed):
                if not want.holds(got):
                    return f"{n} within {want.text}", f"{n} = {show(got)}"
            elif not same(got, want):
                return f"{n} = {show(want)}", f"{n} = {show(got)}"
        if adopt:
            for n in self.controlled:
                run.ctrl[n] = exact(state[n])
        return None

    # -- actions ---------------------------------------------------------------------------
    def execute(self, run: RunState, action: Function, state: dict[str, object] | None) -> None:
        """Apply ``action``'s effects, evaluated in ``state`` (None: not usable)."""
        env: dict[str, object] = {
            n: v
            for n, v in run.ctrl.items()
            if v is not UNKNOWN_VALUE and not isinstance(v, Allowed)
        }
        if state is not None:
            env.update({n: state[n] for n in self.observed})
        new: dict[str, object] = {}
        for e in action.effects:
            var = self.spec.variables[e.var]
            if var.kind == "hidden":
                continue
            try:
                if e.kind == "set":
                    new[e.var] = evaluate(e.exprs[0], env)
                elif var.kind == "controlled":
                    new[e.var] = self._allowed(var, e.kind, [evaluate(x, env) for x in e.exprs])
                else:
                    new[e.var] = UNKNOWN_VALUE
            except (KeyError, ZeroDivisionError, TypeError, ValueError):
                new[e.var] = UNKNOWN_VALUE
        for n in self.controlled:
            if n in new:
                run.ctrl[n] = new[n]
        if state is None:
            run.mid = None
        else:
            mid = {n: state[n] for n in self.observed} | run.ctrl | new
            # a variable left to a nondeterministic effect (or unknown) is unknown in mid
            run.mid = {
                k: v
                for k, v in mid.items()
                if v is not UNKNOWN_VALUE and not isinstance(v, Allowed)
            }

    def stutter(self, run: RunState, state: dict[str, object] | None) -> None:
        """Nothing executed: ``mid`` is the state as it is (its controlled values the run's)."""
        run.last = state
        if state is None:
            run.mid = None
            return
        mid = {n: state[n] for n in self.observed} | run.ctrl
        run.mid = {
            k: v for k, v in mid.items() if v is not UNKNOWN_VALUE and not isinstance(v, Allowed)
        }

    @staticmethod
    def _allowed(var: Variable, kind: str, values: list[Any]) -> Allowed | object:
        if kind == "any":
            return UNKNOWN_VALUE  # the domain check of the next state is all
        if kind == "between":
            lo, hi = (Fraction(v) for v in values)
            return Allowed(
                f"[{show(lo)}, {show(hi)}]",
                lambda x: is_num(x) and lo <= exact(x) <= hi,  # type: ignore[operator]
            )
        return Allowed(
            "{" + ", ".join(show(v) for v in values) + "}",
            lambda x: any(same(x, v) for v in values),
        )

    # -- the rules of a judged state -------------------------------------------------------
    def judge(
        self, run: RunState, fn: str, t: Fraction, state: dict[str, object], raw: dict[str, Any]
    ) -> None:
        """Every rule an allowed decision of ``fn`` at time ``t`` in ``state`` must meet."""
        ts = Fraction(raw["timestamp"])
        if t - ts > self.max_age:
            raise Diverged(
                "time",
                f"a state at most time.max_state_age_s = {show(self.max_age)} s old",
                f"{fn} judged on a state {show(t - ts)} s old (timestamp {raw['timestamp']!r}, "
                f"decision at {float(t)!r})",
            )
        if ts - t > self.skew:
            raise Diverged(
                "time",
                f"a timestamp at most time.max_clock_skew_s = {show(self.skew)} s ahead",
                f"timestamp {raw['timestamp']!r}, {show(ts - t)} s after the decision",
            )
        if run.last_ts is not None and ts < run.last_ts:
            raise Diverged(
                "time",
                f"measured timestamps that never decrease (the last was {float(run.last_ts)!r})",
                f"timestamp {raw['timestamp']!r}",
            )
        if run.last_exec is not None:
            prev, at, line = run.last_exec
            declared = self.duration.get(prev, Fraction(0))
            done = run.finished if run.finished is not None else at + declared
            if ts < done:
                how = (
                    "the completion the plant reported"
                    if run.finished is not None
                    else f"decision time + time.duration_s.{prev} = {show(declared)} s"
                )
                raise Diverged(
                    "time",
                    f"a state measured after {prev} (allowed at {float(at)!r}, line {line}) "
                    f"finished: timestamp >= {float(done)!r} ({how})",
                    f"{fn} judged on a state measured at {raw['timestamp']!r}",
                )
        mismatch = self.compare(run, raw, adopt=False)
        if mismatch is not None:
            raise Diverged(
                "effect",
                f"the controlled values the executed actions' effects give: {mismatch[0]}",
                f"{mismatch[1]} in the state {fn} was judged on",
            )
        for a in self.state_rules:
            if evaluate(a.expr, state) is not True:
                raise Diverged(
                    "environment", f"the assumption {a.id}: {a.text}", values_of(a.expr, state)
                )
        if run.mid is not None:
            for r, now in self.transitions:
                if now <= set(run.mid) and evaluate(r.expr, run.mid, state) is not True:
                    raise Diverged(
                        "environment",
                        f"env:{r.id}: {r.text} (from the state the last action left to this one)",
                        values_of(r.expr, state, run.mid),
                    )
        for p in self.latches:
            assert p.flag is not None
            if state[p.flag] is True and fn not in p.allowed:
                raise Diverged(
                    "latch",
                    f"only {', '.join(p.allowed)} while {p.flag} is set ({p.id})",
                    f"{fn} allowed",
                )
        guard = self.spec.functions[fn].guard
        if evaluate(guard, state) is not True:
            raise Diverged("guard", f"{fn}'s guard to hold", failed(guard, state))
        for p in self.only_if:
            cond = p.condition
            assert cond is not None
            if p.function == fn and evaluate(cond, state) is not True:
                raise Diverged(
                    "invariant",
                    f"{fn} only if {p.id}: {p.texts.get('only_if', '')}",
                    failed(cond, state),
                )
        for p in self.invariants:
            cond = p.condition
            assert cond is not None
            if evaluate(cond, state) is not True:
                raise Diverged(
                    "invariant",
                    f"the invariant {p.id}: {p.texts.get('always', '')}",
                    failed(cond, state),
                )


def failed(expr: Expr, state: Mapping[str, object]) -> str:
    """The false clauses of ``expr`` in ``state``, with the values they read."""
    parts = []
    for f in explain(expr, state):
        values = ", ".join(f"{k} = {show(v)}" for k, v in f.values.items())
        parts.append(f"{to_text(f.node)} is false ({values})")
    return "; ".join(parts) or values_of(expr, state)


def values_of(
    expr: Expr, state: Mapping[str, object], mid: Mapping[str, object] | None = None
) -> str:
    """The values ``expr`` reads, for a message: ``x = 1, next(y) = 2``."""
    parts = []
    for name, nxt in sorted(state_vars(expr)):
        if mid is not None and nxt:
            parts.append(f"next({name}) = {show(state.get(name))}")
        elif mid is not None:
            parts.append(f"{name} = {show(mid.get(name))}")
        else:
            parts.append(f"{name} = {show(state.get(name))}")
    return ", ".join(parts) or "a state where it is false"
