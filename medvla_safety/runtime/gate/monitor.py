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

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, cast

from medvla_safety.errors import GateConfigError
from medvla_safety.runtime.expr.check import state_vars
from medvla_safety.runtime.expr.compile import (
    _Codegen,
    compile_predicate,
    define_function,
    float_below,
)
from medvla_safety.runtime.expr.nodes import Abs, Arith, Cmp, Expr, Kind, Var, walk
from medvla_safety.runtime.expr.reference import evaluate, reads
from medvla_safety.runtime.gate.decision import Check, Reason
from medvla_safety.runtime.gate.state import TIMESTAMP
from medvla_safety.runtime.spec.compiled import Function, Spec

__all__ = ["Controlled", "Monitor", "run_problem"]

Pair = Callable[[Mapping[str, Any], Mapping[str, Any]], Any]
"""A function compiled to read two mappings: ``f(s, m)``."""

Triple = Callable[[Mapping[str, Any], Mapping[str, Any], Mapping[str, Any]], bool]
"""A function compiled to read three mappings: ``f(s, v, m)``."""


class _TwoMappings(_Codegen):
    """The runtime backend's code, with each variable read from ``s`` or from ``m``.

    ``from_m(var)`` says which: for a transition rule, ``next(x)`` is read from the next state
    ``s`` and ``x`` from ``mid``; for an effect, a controlled variable from the gate's values.
    The generated code is otherwise the backend's own (the same exact comparisons).
    """

    def __init__(self, from_m: Callable[[Var], bool]) -> None:
        super().__init__()
        self.from_m = from_m

    def _var(self, n: Var) -> str:
        return f"{'m' if self.from_m(n) else 's'}[{n.name!r}]"

    def pred(self, n: Expr) -> str:
        return self._var(n) if isinstance(n, Var) else super().pred(n)

    def rounding_free(self, n: Expr) -> str | None:
        return self._var(n) if isinstance(n, Var) else super().rounding_free(n)

    def frac(self, n: Expr) -> str:
        if isinstance(n, Var):
            code = self._var(n)
            return f"_F({code})" if n.type and n.type.kind is Kind.REAL else code
        return super().frac(n)

    def value_exact(self, n: Expr) -> str:
        if isinstance(n, Var) and n.type is not None and n.type.kind is Kind.ENUM:
            return self._var(n)
        return super().value_exact(n)

    def value(self, n: Expr) -> str:
        """``compile_value``'s body: reals as the nearest float, ints as ``int``."""
        body = self.value_exact(n)
        if n.type is not None and n.type.kind is Kind.REAL:
            return f"float({body})"
        if n.type is not None and n.type.kind is Kind.INT:
            return f"int({body})"
        return body

    def build(self, body: str, name: str) -> Pair:
        source = f"def {name}(s, m):\n    return {body}\n"
        return cast(Pair, define_function(name, source, self.consts))


def _is_now(n: Var) -> bool:
    return not n.next


def _drift(expr: Expr) -> tuple[Var, Var, float] | None:
    """``(a, b, K)`` for a drift bound ``abs(a - b) <= bound`` (K: the bound rounded down)."""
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
        return None
    bound = evaluate(expr.right, {})
    return expr.left.arg.left, expr.left.arg.right, float_below(Fraction(bound))


def _fast(cg: _TwoMappings, expr: Expr, exact: str) -> str:
    """``exact``'s code, with a float fast path for a drift bound ``abs(a - b) <= K``.

    For floats the computed ``d = abs(a - b)`` is within half an ulp of the exact difference
    ``e`` (rounding to nearest), so ``d <= K'`` with ``K'`` the float below ``K`` (K: the
    bound rounded down) proves the rule: ``e <= d + ulp(d)/2 <= K' + ulp(K')/2 < K' + ulp(K')
    = K``. Anything else (a larger ``d``, a non-float, an overflow) is decided exactly.
    """
    drift = _drift(expr)
    if drift is None:
        return exact
    a, b, k = drift
    bound = cg.bind(math.nextafter(k, -math.inf))
    return (
        f"((type(_x := {cg.pred(a)}) is float and type(_y := {cg.pred(b)}) is float "
        f"and abs(_x - _y) <= {bound}) or {exact})"
    )


@dataclass(frozen=True)
class _Rule:
    id: str
    text: str
    holds: Callable[[Mapping[str, Any]], bool]


@dataclass(frozen=True)
class _Transition:
    id: str
    text: str
    holds: Pair  # holds(next state, mid)
    reads_now: frozenset[str]
    code: str  # holds' body, for the rules judged together


class Monitor:
    """The environment rules and assumptions the gate can check, compiled once."""

    def __init__(self, spec: Spec) -> None:
        visible = frozenset(v.name for v in spec.gate_variables)
        self.state_rules: tuple[_Rule, ...] = tuple(
            _Rule(a.id, a.text, compile_predicate(a.expr, f"assume_{i}"))
            for i, a in enumerate(spec.assumptions)
            if {n for n, _ in state_vars(a.expr)} <= visible
        )
        self._cg = cg = _TwoMappings(_is_now)
        rules = []
        for i, r in enumerate(spec.environment):
            used = state_vars(r.expr)
            if not r.transition or not {n for n, _ in used} <= visible:
                continue
            now = frozenset(n for n, nxt in used if not nxt)
            code = _fast(cg, r.expr, cg.pred(r.expr))
            rules.append(_Transition(f"env:{r.id}", r.text, cg.build(code, f"env_{i}"), now, code))
        self.transition_rules: tuple[_Transition, ...] = tuple(rules)
        # the rules judged after a step, by the variables it left unknown in mid: the rules,
        # and one function that holds when all of them hold
        self.judged_by_skip: dict[frozenset[str], tuple[tuple[_Transition, ...], Pair]] = {}
        self.agreed_by_skip: dict[frozenset[str], Triple] = {}  # see agreed
        self.unmonitored: tuple[str, ...] = tuple(
            sorted(
                {a.id for a in spec.assumptions} - {r.id for r in self.state_rules}
                | {f"env:{r.id}" for r in spec.environment if r.transition}
                - {r.id for r in self.transition_rules}
            )
        )

    @property
    def consts(self) -> dict[str, object]:
        """The constants the rules' generated code reads (for code that inlines it)."""
        return self._cg.consts

    def judged(self, skip: frozenset[str]) -> tuple[tuple[_Transition, ...], Pair]:
        """The transition rules that read none of ``skip`` in ``mid``, and their conjunction.

        Computed once per set of skipped variables.
        """
        found = self.judged_by_skip.get(skip)
        if found is None:
            rules = tuple(r for r in self.transition_rules if not r.reads_now & skip)
            body = " and ".join(f"({r.code})" for r in rules) or "True"
            found = rules, self._cg.build(body, f"env_judged_{len(self.judged_by_skip)}")
            self.judged_by_skip[skip] = found
        return found

    def agreed(self, controlled: tuple[str, ...], skip: frozenset[str]) -> Triple:
        """``agreed(s, v, mid)``: the common case of :func:`run_problem`, in one call.

        True when every ``controlled`` value in ``s`` equals its value in ``v`` (of the same
        type, as ``Controlled.same``) and every transition rule judged after ``skip`` holds
        between ``mid`` and ``s`` (as :meth:`judged`'s conjunction). Built once per ``skip``.
        """
        found = self.agreed_by_skip.get(skip)
        if found is None:
            rules = self.judged(skip)[0]
            terms = same_terms(controlled) + [f"({r.code})" for r in rules]
            body = " and ".join(terms) or "True"
            name = f"agreed_{len(self.agreed_by_skip)}"
            source = f"def {name}(s, v, m):\n    return {body}\n"
            found = cast(Triple, define_function(name, source, self._cg.consts))
            self.agreed_by_skip[skip] = found
        return found

    def check(
        self, state: Mapping[str, Any], mid: Mapping[str, Any] | None, skip: frozenset[str]
    ) -> Reason | None:
        """The first monitored assumption ``state`` violates (after ``mid``), else None.

        Args:
            state: A validated snapshot.
            mid: The state after the last executed action's effects (None: no previous step
                to judge, e.g. after a restart).
            skip: Variables whose ``mid`` value is unknown (set by a nondeterministic effect):
                transition rules reading them in ``mid`` are not judged on this step.
        """
        for r in self.state_rules:
            if not r.holds(state):
                return self._reason(r)
        if mid is not None:
            rules, all_hold = self.judged_by_skip.get(skip) or self.judged(skip)
            if not all_hold(state, mid):  # then find the first rule it violates
                for t in rules:
                    if not t.holds(state, mid):
                        return self._reason(t)
        return None

    @staticmethod
    def _reason(rule: _Rule | _Transition) -> Reason:
        return Reason(
            Check.ASSUMPTION,
            "assumption-violated",
            f"the state violates the spec's assumption {rule.id}: {rule.text}",
            f"{rule.id}: {rule.text}",
        )


@dataclass(frozen=True)
class _Effects:
    """One action's effects on the gate-visible variables, compiled once.

    ``values(state, controlled)`` computes every deterministic effect at once (a tuple in the
    order of ``names``), reading the controlled variables from the gate's values. ``apply``
    is the common step in one call, for an action without nondeterministic effects on a
    valid state: it computes the same values, then (nothing written unless all were
    computed) writes the controlled ones into the gate's values and returns ``mid``.
    """

    names: tuple[str, ...]
    values: Pair
    apply: Pair
    controlled: tuple[tuple[int, str], ...]
    nondet: tuple[tuple[str, str, tuple[Pair, ...]], ...]
    unknown: frozenset[str]


class Controlled:
    """The gate's own copy of the controlled variables, and the state its last action left.

    Raises:
        GateConfigError: A controlled variable has no initial value in the spec.
    """

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.names: tuple[str, ...] = tuple(
            v.name for v in spec.variables.values() if v.kind == "controlled"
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
        self.same = _same_values(self.names)  # see compare; the gate calls it first
        self.values: dict[str, Any] = {}
        self.pending: dict[str, Callable[[Any], bool]] = {}
        self.held: dict[str, Any] = {}  # a pending variable's value before its effect
        self.mid: dict[str, Any] | None = None
        self.last: dict[str, Any] | None = None
        self.skip: frozenset[str] = frozenset()
        self.lost = False
        self.restart()

    def _compile(self, action: Function, visible: set[str]) -> _Effects:
        names, bodies, nondet, unknown = [], [], [], set()
        controlled = frozenset(self.names)
        cg = _TwoMappings(lambda n: n.name in controlled)
        for e in action.effects:
            if e.var not in visible:
                continue
            if e.kind == "set":
                names.append(e.var)
                bodies.append(cg.value(e.exprs[0]))
            else:
                unknown.add(e.var)
                if e.var in controlled:
                    fns = []
                    for x in e.exprs:
                        one = _TwoMappings(cg.from_m)
                        fns.append(one.build(one.value(x), f"effect_{e.var}"))
                    nondet.append((e.var, e.kind, tuple(fns)))
        label = "".join(ch if ch.isalnum() else "_" for ch in action.label)
        body = "(" + "".join(f"{b}, " for b in bodies) + ")"
        return _Effects(
            tuple(names),
            cg.build(body, f"effects_{label}"),
            _apply(cg, names, bodies, controlled, f"apply_{label}"),
            tuple((i, n) for i, n in enumerate(names) if n in controlled),
            tuple(nondet),
            frozenset(unknown),
        )

    def restart(self) -> None:
        """Back to the spec's initial values, with no previous step."""
        self.values = dict(self.initial)
        self.pending = {}
        self.held = {}
        self.mid = None
        self.last = None
        self.skip = frozenset()
        self.lost = False

    def state_for(self, measured: Mapping[str, object], timestamp: float) -> dict[str, Any]:
        """The run's state: ``measured`` (the observed variables), the controlled ones, the time.

        The one place a state to judge is composed. A pending controlled variable (after a
        nondeterministic effect) is taken from ``measured`` when the plant measures it, else
        its value before the effect; :meth:`compare` then judges whether the effect allows it.
        """
        state: dict[str, Any] = {**self.held, **measured} if self.held else dict(measured)
        state.update(self.values)
        state[TIMESTAMP] = timestamp
        return state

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
        pending = self.pending
        values = self.values
        if not pending and self.same(state, values):  # equal, of the same types: agreed
            return None
        for name in self.names:
            value = state[name]
            if pending and name in pending:
                if not pending[name](value):
                    return Reason(
                        Check.STATE,
                        "controlled-mismatch",
                        f"{name} = {value!r} is not a value the last action's effect allows",
                    )
                continue
            expected = values[name]
            if value != expected or (
                type(value) is not type(expected) and not _same_number(value, expected)
            ):
                return Reason(
                    Check.STATE,
                    "controlled-mismatch",
                    f"{name} = {value!r}, but the gate's run has {name} = {expected!r}; "
                    "controlled variables change only by the effects of executed decisions",
                )
        if pending:
            for name in pending:
                values[name] = state[name]
            self.pending = {}
            self.held = {}
        return None

    def execute(self, label: str, state: dict[str, Any] | None) -> None:
        """Apply ``label``'s effects (evaluated in ``state``, the gate's values for controlled).

        ``state`` is the validated snapshot the action was decided in; None when it was not
        valid, in which case the observed part of ``mid`` is unknown and no transition rule is
        judged on the next state.
        """
        fx = self.effects[label]
        self.last = state
        values = self.values
        if state is not None and not fx.nondet and not self.pending:  # the common step
            try:
                mid = fx.apply(state, values)
            except Exception:
                self.lost = True
                self.mid = None
                return
            self.mid = mid
            self.skip = fx.unknown
            return
        # controlled variables are read from the gate's values only: a pending one is not
        # there, so an effect that reads it cannot be computed (the run is lost), as is one
        # that reads an observed variable of an invalid state
        s = state if state is not None else {}
        try:
            new = fx.values(s, values)
            pending = (
                {
                    var: self._allows(kind, fns, s, values) or _anything
                    for var, kind, fns in fx.nondet
                }
                if fx.nondet
                else {}
            )
        except Exception:
            self.lost = True
            self.mid = None
            return
        for i, name in fx.controlled:
            values[name] = new[i]
        if self.pending or pending:
            # a variable still pending (its next value not yet seen, e.g. after a halt in an
            # invalid state) stays pending unless this action set it
            kept = {k: v for k, v in self.pending.items() if k not in values}
            held = {k: v for k, v in self.held.items() if k in kept}
            for var in pending:
                if var in values:
                    held[var] = values.pop(var)
            self.pending = kept | pending
            self.held = held
        if state is None:
            self.mid = None
            self.skip = frozenset()
        else:
            mid = state.copy()
            mid.update(zip(fx.names, new, strict=True))
            self.mid = mid
            self.skip = fx.unknown

    def reset(self, label: str | None) -> None:
        """An operator reset: its effects (when the spec has one), and no previous step."""
        if label is not None:
            self.execute(label, self.last)
        self.mid = None
        self.skip = frozenset()

    def stutter(self, state: dict[str, Any] | None) -> None:
        """Nothing executed (a rejection of a latched gate): the environment moved alone.

        ``state`` (the gate's own snapshot, never changed afterwards) is ``mid`` as it is.
        """
        self.last = state
        self.mid = state
        self.skip = frozenset()

    def _allows(
        self, kind: str, fns: tuple[Pair, ...], s: Mapping[str, Any], c: Mapping[str, Any]
    ) -> Callable[[Any], bool] | None:
        """What the next value may be; None for ``any`` (the validator's domain check is all)."""
        if kind == "any":
            return None
        values = [fn(s, c) for fn in fns]
        if kind == "between":
            lo, hi = (Fraction(v) for v in values)

            def within(x: Any, lo: Fraction = lo, hi: Fraction = hi) -> bool:
                return type(x) in (int, float) and lo <= Fraction(x) <= hi

            return within
        options = frozenset(values)

        def one_of(x: Any) -> bool:
            return any(x == o and type(x) is type(o) for o in options)

        return one_of


def run_problem(run: Controlled, monitor: Monitor, snap: dict[str, Any]) -> Reason | None:
    """``run.compare(snap) or monitor.check(snap, run.mid, run.skip)``, their common case first.

    Controlled values equal to the gate's and every judged transition rule holding is what
    both would find: one generated call (:meth:`Monitor.agreed`) answers that; anything else
    asks them.
    """
    mid = run.mid
    if mid is not None and not run.lost and not run.pending and not monitor.state_rules:
        agreed = monitor.agreed_by_skip.get(run.skip) or monitor.agreed(run.names, run.skip)
        if agreed(snap, run.values, mid):
            return None
    if run.lost or run.pending or not run.same(snap, run.values):
        problem = run.compare(snap)
        if problem is not None:
            return problem
    if mid is not None and not monitor.state_rules:
        judged = monitor.judged_by_skip.get(run.skip)
        if judged is not None and judged[1](snap, mid):
            return None
    return monitor.check(snap, mid, run.skip)


def _apply(
    cg: _TwoMappings, names: list[str], bodies: list[str], controlled: frozenset[str], name: str
) -> Pair:
    """``_Effects.apply``: the values computed first, then written (``m``: the gate's values)."""
    lines = [f"    _v{i} = {b}" for i, b in enumerate(bodies)]
    lines += [f"    m[{n!r}] = _v{i}" for i, n in enumerate(names) if n in controlled]
    lines.append("    mid = s.copy()")
    lines += [f"    mid[{n!r}] = _v{i}" for i, n in enumerate(names)]
    source = f"def {name}(s, m):\n" + "\n".join(lines) + "\n    return mid\n"
    return cast(Pair, define_function(name, source, cg.consts))


def same_terms(names: tuple[str, ...]) -> list[str]:
    """One term per name: its value in ``s`` equals its value in ``v``, of the same type."""
    return [f"(_x := s[{n!r}]) == (_y := v[{n!r}]) and type(_x) is type(_y)" for n in names]


def _same_values(names: tuple[str, ...]) -> Pair:
    """``same(s, v)``: every name's value in ``s`` equals its value in ``v``, of the same type.

    Where it holds, :meth:`Controlled.compare` finds no mismatch; where it does not, the
    comparison runs name by name (which also accepts an int for an equal float).
    """
    source = "def same(s, v):\n    return " + (" and ".join(same_terms(names)) or "True") + "\n"
    return cast(Pair, define_function("same", source, {}, label="controlled-same"))


def _anything(value: Any) -> bool:
    return True


def _same_number(a: Any, b: Any) -> bool:
    return type(a) in (int, float) and type(b) in (int, float) and not isinstance(a, bool)
