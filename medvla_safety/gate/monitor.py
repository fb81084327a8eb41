"""What the gate keeps between decisions: its own controlled variables and the last state.

The proof is about paths of the spec's transition system: a decision state, an action whose
guard holds, its effects, then the environment's move within the declared rules. The gate makes
its run such a path (the refinement argument):

* :class:`Controlled` owns the controlled variables: their initial values come from the spec,
  each executed action (an allowed function, the halt function the halt protocol runs, an
  operator reset) applies its effects to the gate's own copy, and a caller whose controlled
  values disagree is rejected. A nondeterministic effect (``any``, ``between``, ``one_of``)
  leaves the variable *pending*: the next state may hold any value the effect allows, and the
  gate adopts it from then on.
* :class:`Monitor` checks the environment rules and assumptions that read only gate-visible
  variables: state rules on every state, transition rules between the state after the last
  executed action's effects (``mid``) and the next state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Final, cast

from medvla_safety.errors import GateConfigError
from medvla_safety.expr.check import state_vars
from medvla_safety.expr.compile import compile_predicate, compile_value, float_below
from medvla_safety.expr.nodes import Abs, Arith, Cmp, Expr, Var, walk
from medvla_safety.expr.reference import evaluate, reads
from medvla_safety.gate.decision import Check, Reason
from medvla_safety.spec.compiled import Action, Spec

__all__ = ["PRE", "Controlled", "Monitor"]

PRE: Final = "\0pre:"
"""The prefix of the ``mid`` state's values in a transition rule's compiled environment."""


def _prefix_current(node: Expr) -> Expr:
    """``node`` with every current-state variable renamed ``PRE + name`` and ``next(x)`` as x."""
    if isinstance(node, Var):
        return dataclasses.replace(node, name=node.name if node.next else PRE + node.name)
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(node):
        value = getattr(node, f.name)
        if f.name != "type" and dataclasses.is_dataclass(value):
            changes[f.name] = _prefix_current(cast(Expr, value))
        elif isinstance(value, tuple) and value and all(dataclasses.is_dataclass(x) for x in value):
            changes[f.name] = tuple(_prefix_current(x) for x in value)
    return dataclasses.replace(node, **changes) if changes else node


def _fast(
    expr: Expr, exact: Callable[[Mapping[str, Any]], bool]
) -> Callable[[Mapping[str, Any]], bool]:
    """``exact``, with a float fast path for a drift bound ``abs(a - b) <= K``.

    For floats the computed ``d = abs(a - b)`` is within half an ulp of the exact difference,
    so ``d + ulp(d) <= K`` (K rounded down) proves the rule; anything else is decided exactly.
    """
    if not (
        isinstance(expr, Cmp)
        and expr.op == "<="
        and isinstance(expr.left, Abs)
        and isinstance(expr.left.arg, Arith)
        and expr.left.arg.op == "-"
        and isinstance(expr.left.arg.left, Var)
        and isinstance(expr.left.arg.right, Var)
        and not reads(expr.right)
        and not any(isinstance(n, Var) for n in walk(expr.right))
    ):
        return exact
    a, b = expr.left.arg.left.name, expr.left.arg.right.name
    bound = evaluate(expr.right, {})
    k = float_below(Fraction(bound))
    ulp = math.ulp

    def holds(s: Mapping[str, Any]) -> bool:
        x, y = s[a], s[b]
        if type(x) is float and type(y) is float:
            d = abs(x - y)
            if d + ulp(d) <= k:
                return True
        return exact(s)

    return holds


@dataclass(frozen=True)
class _Rule:
    id: str
    text: str
    holds: Callable[[Mapping[str, Any]], bool]
    reads_now: frozenset[str]


class Monitor:
    """The environment rules and assumptions the gate can check, compiled once."""

    def __init__(self, spec: Spec) -> None:
        visible = frozenset(v.name for v in spec.gate_variables)
        self.state_rules: tuple[_Rule, ...] = tuple(
            _Rule(a.id, a.text, compile_predicate(a.expr, f"assume_{i}"), frozenset())
            for i, a in enumerate(spec.assumptions)
            if {n for n, _ in state_vars(a.expr)} <= visible
        )
        rules = []
        for i, r in enumerate(spec.environment):
            used = state_vars(r.expr)
            if not r.transition or not {n for n, _ in used} <= visible:
                continue
            now = frozenset(n for n, nxt in used if not nxt)
            body = _prefix_current(r.expr)
            holds = _fast(body, compile_predicate(body, f"env_{i}"))
            rules.append(_Rule(f"env:{r.id}", r.text, holds, now))
        self.transition_rules: tuple[_Rule, ...] = tuple(rules)
        self.unmonitored: tuple[str, ...] = tuple(
            sorted(
                {a.id for a in spec.assumptions} - {r.id for r in self.state_rules}
                | {f"env:{r.id}" for r in spec.environment if r.transition}
                - {r.id for r in self.transition_rules}
            )
        )

    def check(
        self, state: Mapping[str, Any], mid: Mapping[str, Any] | None, skip: frozenset[str]
    ) -> Reason | None:
        """The first monitored assumption ``state`` violates (after ``mid``), else None.

        Args:
            state: A validated snapshot.
            mid: The state after the last executed action's effects, its keys prefixed with
                :data:`PRE` (None: no previous step to judge, e.g. after a restart).
            skip: Variables whose ``mid`` value is unknown (set by a nondeterministic effect):
                transition rules reading them in ``mid`` are not judged on this step.
        """
        for r in self.state_rules:
            if not r.holds(state):
                return self._reason(r, state)
        if mid is not None and self.transition_rules:
            env = {**state, **mid}
            for r in self.transition_rules:
                if r.reads_now & skip:
                    continue
                if not r.holds(env):
                    return self._reason(r, state)
        return None

    @staticmethod
    def _reason(rule: _Rule, state: Mapping[str, Any]) -> Reason:
        return Reason(
            Check.ASSUMPTION,
            "assumption-violated",
            f"the state violates the spec's assumption {rule.id}: {rule.text}",
            f"{rule.id}: {rule.text}",
        )


@dataclass(frozen=True)
class _Effects:
    sets: tuple[tuple[str, Callable[[Mapping[str, Any]], Any]], ...]
    nondet: tuple[tuple[str, str, tuple[Callable[[Mapping[str, Any]], Any], ...]], ...]
    unknown: frozenset[str]


class Controlled:
    """The gate's own copy of the controlled variables, and the state its last action left.

    Raises:
        GateConfigError: A controlled variable has no initial value in the spec.
    """

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.names: tuple[str, ...] = tuple(
            v.name for v in spec.variables.values() if v.role == "controlled"
        )
        missing = [n for n in self.names if spec.variables[n].initial is None]
        if missing:
            raise GateConfigError(
                f"controlled variable {missing[0]!r} has no 'initial' value in the spec: the gate "
                "owns the controlled variables and must know where a run starts"
            )
        self.initial: dict[str, Any] = {n: spec.variables[n].initial for n in self.names}
        visible = {v.name for v in spec.gate_variables}
        self.effects: dict[str, _Effects] = {
            a.label: self._compile(a, visible) for a in spec.actions
        }
        self.values: dict[str, Any] = {}
        self.pending: dict[str, Callable[[Any], bool]] = {}
        self.mid: dict[str, Any] | None = None
        self.last: Mapping[str, Any] | None = None
        self.skip: frozenset[str] = frozenset()
        self.lost = False
        self.restart()

    def _compile(self, action: Action, visible: set[str]) -> _Effects:
        sets, nondet, unknown = [], [], set()
        for e in action.effects:
            if e.var not in visible:
                continue
            fns = tuple(compile_value(x, f"effect_{e.var}") for x in e.exprs)
            if e.kind == "set":
                sets.append((e.var, fns[0]))
            else:
                unknown.add(e.var)
                if e.var in self.names:
                    nondet.append((e.var, e.kind, fns))
        return _Effects(tuple(sets), tuple(nondet), frozenset(unknown))

    def restart(self) -> None:
        """Back to the spec's initial values, with no previous step."""
        self.values = dict(self.initial)
        self.pending = {}
        self.mid = None
        self.last = None
        self.skip = frozenset()
        self.lost = False

    def compare(self, state: Mapping[str, Any]) -> Reason | None:
        """Why the caller's controlled values disagree with the gate's, else None.

        A pending variable (after a nondeterministic effect) is adopted from ``state`` when the
        effect allows its value.
        """
        if self.lost:
            return Reason(
                Check.STATE,
                "controlled-unknown",
                "the gate lost track of the controlled variables (an effect could not be "
                "computed); restart the run",
            )
        for name in self.names:
            value = state[name]
            if name in self.pending:
                if not self.pending[name](value):
                    return Reason(
                        Check.STATE,
                        "controlled-mismatch",
                        f"{name} = {value!r} is not a value the last action's effect allows",
                    )
                continue
            expected = self.values[name]
            if value != expected or (
                type(value) is not type(expected) and not _same_number(value, expected)
            ):
                return Reason(
                    Check.STATE,
                    "controlled-mismatch",
                    f"{name} = {value!r}, but the gate's run has {name} = {expected!r}; "
                    "controlled variables change only by the effects of executed decisions",
                )
        if self.pending:
            for name in self.pending:
                self.values[name] = state[name]
            self.pending = {}
        return None

    def execute(self, label: str, state: Mapping[str, Any] | None) -> None:
        """Apply ``label``'s effects (evaluated in ``state``, the gate's values for controlled).

        ``state`` is the validated snapshot the action was decided in; None when it was not
        valid, in which case the observed part of ``mid`` is unknown and no transition rule is
        judged on the next state.
        """
        fx = self.effects[label]
        self.last = state
        env = {**(state or {}), **self.values}
        try:
            updates = {var: fn(env) for var, fn in fx.sets}
            pending = {var: self._allows(kind, fns, env) for var, kind, fns in fx.nondet}
        except Exception:  # an effect that reads what an invalid state did not give
            self.lost = True
            self.mid = None
            return
        self.values.update({k: v for k, v in updates.items() if k in self.values})
        for var in pending:
            self.values.pop(var, None)
        self.pending = {k: v for k, v in pending.items() if v is not None}
        for var, check in pending.items():
            if check is None:  # 'any': the validator's domain check is the whole constraint
                self.pending[var] = _anything
        if state is None:
            self.mid = None
            self.skip = frozenset()
        else:
            mid = {**state, **updates}
            self.mid = {PRE + k: v for k, v in mid.items()}
            self.skip = fx.unknown

    def reset(self, label: str | None) -> None:
        """An operator reset: its effects (when the spec has one), and no previous step."""
        if label is not None:
            self.execute(label, self.last)
        self.mid = None
        self.skip = frozenset()

    def stutter(self, state: Mapping[str, Any] | None) -> None:
        """Nothing executed (a rejection of a latched gate): the environment moved alone."""
        self.last = state
        self.mid = None if state is None else {PRE + k: v for k, v in state.items()}
        self.skip = frozenset()

    def _allows(
        self, kind: str, fns: tuple[Callable[[Mapping[str, Any]], Any], ...], env: Mapping[str, Any]
    ) -> Callable[[Any], bool] | None:
        if kind == "any":
            return None
        values = [fn(env) for fn in fns]
        if kind == "between":
            lo, hi = (Fraction(v) for v in values)

            def within(x: Any, lo: Fraction = lo, hi: Fraction = hi) -> bool:
                return type(x) in (int, float) and lo <= Fraction(x) <= hi

            return within
        options = frozenset(values)

        def one_of(x: Any) -> bool:
            return any(x == o and type(x) is type(o) for o in options)

        return one_of


def _anything(value: Any) -> bool:
    return True


def _same_number(a: Any, b: Any) -> bool:
    return type(a) in (int, float) and type(b) in (int, float) and not isinstance(a, bool)
