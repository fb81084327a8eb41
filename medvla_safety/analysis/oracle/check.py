"""Every property kind and well-formedness check, decided on the explicit state space."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Collection, Iterable, Sequence
from fractions import Fraction

from medvla_safety.analysis.oracle.results import OracleReport, OracleResult, OracleStep, Outcome
from medvla_safety.analysis.oracle.space import Limits, Space, State, TooLarge
from medvla_safety.runtime.expr.nodes import BOOL, And, Expr, Implies, Kind, Not, Value, Var
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.expr.text import format_value
from medvla_safety.runtime.spec.compiled import Property, Spec

__all__ = [
    "WF_CHECKS",
    "OracleReport",
    "OracleResult",
    "OracleStep",
    "Outcome",
    "check_spec",
]

WF_CHECKS = (
    "wf:assumptions-consistent",
    "wf:init-satisfiable",
    "wf:effects-in-domain",
    "wf:steps-complete",
)
"""The built-in checks the oracle decides, by the prover's ids."""

SAFETY = ("invariant", "action", "always_enabled", "latch", "terminates", "step")
KEPT = ("invariant", "action", "always_enabled", "latch", "step")
"""The kinds a re-ask or a reset must keep: a state lemma, a latch's flag, a step relation."""
EXISTS = ("reachable", "live")


class _Checker:
    def __init__(self, space: Space) -> None:
        self.sp = space
        self.spec = space.spec
        self.lemmas: list[Expr] = []

    # -- helpers -----------------------------------------------------------------------------

    def steps(self, path: Sequence[tuple[State, str | None]]) -> tuple[OracleStep, ...]:
        return tuple(OracleStep(self.sp.env(s), a) for s, a in path)

    def to(self, state: State, *then: tuple[str, State]) -> tuple[OracleStep, ...]:
        path: list[tuple[State, str | None]] = list(self.sp.path_to(state))
        for label, nxt in then:
            path[-1] = (path[-1][0], label)
            path.append((nxt, None))
        return self.steps(path)

    def result(
        self,
        prop_id: str,
        kind: str,
        ok: bool,
        reason: str,
        path: tuple[OracleStep, ...] = (),
        *,
        from_init: bool = True,
        existence: bool = False,
    ) -> OracleResult:
        exact = self.sp.exact or (ok if existence else not ok)
        return OracleResult(
            prop_id,
            kind,
            Outcome.HOLDS if ok else Outcome.VIOLATED,
            reason,
            path,
            from_init,
            exact,
        )

    def step_breaker(self, prop: Property) -> Callable[[State, str, State], bool] | None:
        """Whether a step ``(s, label, post)`` breaks ``prop``; None: no step can.

        A latch: its flag is cleared by a step other than its clearers. A ``step`` relation:
        it fails across a step it speaks of (every step, or its function's).
        """
        if prop.kind == "latch" and prop.flag is not None:
            i = self.sp.names.index(prop.flag)
            clearers = {f"operator:{c}" for c in prop.cleared_by}
            return lambda s, label, post: (
                s[i] is True and label not in clearers and post[i] is not True
            )
        if prop.kind == "step" and prop.condition is not None:
            fn, rel, holds = prop.function, prop.condition, self.sp.holds
            return lambda s, label, post: fn in (None, label) and not holds(rel, s, post)
        return None

    def reachable_edges(self) -> Iterable[tuple[State, str, State]]:
        for s, out in self.sp.edges.items():
            for label, post in out:
                yield s, label, post

    # -- property kinds ----------------------------------------------------------------------

    def state_property(self, prop: Property, cond: Expr, what: str) -> OracleResult:
        for s in self.sp.reachable:
            if not self.sp.holds(cond, s):
                return self.result(prop.id, prop.kind, False, what, self.to(s))
        return self.result(prop.id, prop.kind, True, "holds in every reachable state")

    def invariant(self, prop: Property) -> OracleResult:
        assert prop.condition is not None
        return self.state_property(prop, prop.condition, "a reachable state breaks it")

    def always_enabled(self, prop: Property) -> OracleResult:
        assert prop.function is not None
        guard = self.spec.functions[prop.function].guard
        return self.state_property(prop, guard, f"{prop.function} is disabled here")

    def action(self, prop: Property) -> OracleResult:
        assert prop.function is not None and prop.condition is not None
        fn = self.spec.functions[prop.function]
        if not prop.during_execution:
            cond = Implies(fn.guard, prop.condition, type=BOOL)
            return self.state_property(prop, cond, f"{prop.function} is enabled here")
        timing = self.spec.timing
        if timing is None or prop.function not in timing.duration_s:
            return OracleResult(
                prop.id, prop.kind, Outcome.UNSUPPORTED, "during_execution without a duration"
            )
        window = timing.window_s(prop.function)
        exact = True
        for s in self.sp.reachable:
            if not self.sp.enabled(fn, s):
                continue
            env = self.sp.env(s)
            axes: list[tuple[str, list[Value]]] = []
            for name, rate in timing.drift_per_s.items():
                values, whole = self.drifted(name, env[name], rate * window)
                exact = exact and whole
                axes.append((name, values))
            for combo in itertools.product(*(vals for _, vals in axes)):
                moved = dict(env)
                moved.update({n: x for (n, _), x in zip(axes, combo, strict=True)})
                if not bool(evaluate(prop.condition, moved)):
                    steps = self.to(s)
                    instant = OracleStep(moved, None)
                    return self.result(
                        prop.id,
                        prop.kind,
                        False,
                        f"{prop.function} is enabled in the last decision state and the "
                        "condition fails at an instant of its execution (the last line: the "
                        f"hidden variables drifted, window {format_value(window)} s)",
                        (*steps, instant),
                    )
        r = self.result(prop.id, prop.kind, True, "holds over every execution window")
        if not exact:
            r = OracleResult(
                r.id, r.kind, r.outcome, r.reason + " (real drift on a grid)", authoritative=False
            )
        return r

    def drifted(self, name: str, value: Value, bound: Fraction) -> tuple[list[Value], bool]:
        """The values ``name`` may drift to within ``bound`` (complete for integers)."""
        v = self.spec.variables[name]
        assert isinstance(value, int | Fraction) and not isinstance(value, bool)
        lo, hi = value - bound, value + bound
        if v.type.kind is Kind.INT:
            ints = range(math.ceil(lo), math.floor(hi) + 1)
            if len(ints) > self.sp.limits.max_int_values:
                return [math.ceil(lo), value, math.floor(hi)], False
            return list(ints), True
        picks: list[Value] = [lo, value, hi]
        grid = self.sp.domains.get(name, ())
        picks += [x for x in grid if isinstance(x, Fraction | int) and lo <= x <= hi]
        return list(dict.fromkeys(Fraction(p) for p in picks if not isinstance(p, bool | str))), (
            bound == 0
        )

    def latch(self, prop: Property) -> OracleResult:
        assert prop.flag is not None
        i = self.sp.names.index(prop.flag)
        others = [a for n, a in self.spec.functions.items() if n not in prop.allowed]
        for s in self.sp.reachable:
            if s[i] is True:
                for a in others:
                    if self.sp.enabled(a, s):
                        return self.result(
                            prop.id,
                            prop.kind,
                            False,
                            f"{prop.flag} is set and {a.name} is enabled",
                            self.to(s),
                        )
        breaks = self.step_breaker(prop)
        assert breaks is not None
        for s, label, post in self.reachable_edges():
            if breaks(s, label, post):
                return self.result(
                    prop.id,
                    prop.kind,
                    False,
                    f"{label} clears {prop.flag}",
                    self.to(s, (label, post)),
                )
        return self.result(prop.id, prop.kind, True, "the latch holds")

    def terminates(self, prop: Property) -> OracleResult:
        assert prop.condition is not None and prop.measure is not None
        term, meas = prop.condition, prop.measure

        def m(s: State) -> int | Fraction:
            x = evaluate(meas, self.sp.env(s))
            assert not isinstance(x, bool | str)
            return x

        if prop.within is not None:
            for s in self.sp.initial:
                if m(s) > prop.within:
                    return self.result(
                        prop.id,
                        prop.kind,
                        False,
                        f"an initial state has measure {m(s)} > {prop.within}",
                        self.to(s),
                    )
        for s in self.sp.reachable:
            if not self.sp.holds(term, s) and m(s) < 1:
                return self.result(
                    prop.id,
                    prop.kind,
                    False,
                    f"a non-terminal state has measure {m(s)} < 1",
                    self.to(s),
                )
        operators = {a.label for a in self.spec.operator.values()}
        for s, label, post in self.reachable_edges():
            if label in operators or self.sp.holds(term, s):
                continue
            if not self.sp.holds(term, post) and not m(post) < m(s):
                return self.result(
                    prop.id,
                    prop.kind,
                    False,
                    f"{label} from a non-terminal state does not decrease the measure "
                    f"({m(s)} to {m(post)})",
                    self.to(s, (label, post)),
                )
        return self.result(prop.id, prop.kind, True, "the measure ranks every run")

    def step(self, prop: Property) -> OracleResult:
        assert prop.condition is not None
        breaks = self.step_breaker(prop)
        assert breaks is not None
        for s, label, post in self.reachable_edges():
            if breaks(s, label, post):
                return self.result(
                    prop.id,
                    prop.kind,
                    False,
                    f"the step {label} breaks it",
                    self.to(s, (label, post)),
                )
        return self.result(prop.id, prop.kind, True, "holds across every reachable step")

    def witness(self, prop_id: str, kind: str, cond: Expr, what: str) -> OracleResult:
        for s in self.sp.reachable:  # breadth-first order: a shortest witness
            if self.sp.holds(cond, s):
                return self.result(prop_id, kind, True, what, self.to(s), existence=True)
        return self.result(prop_id, kind, False, "no reachable state", existence=True)

    def reachable(self, prop: Property) -> OracleResult:
        assert prop.condition is not None
        return self.witness(prop.id, prop.kind, prop.condition, "a reachable state satisfies it")

    def live(self, prop: Property) -> OracleResult:
        for name in prop.functions:
            r = self.witness(prop.id, prop.kind, self.spec.functions[name].guard, name)
            if r.outcome is Outcome.VIOLATED:
                return OracleResult(
                    r.id,
                    r.kind,
                    r.outcome,
                    f"{name} is enabled in no reachable state",
                    authoritative=r.authoritative,
                )
        return self.result(
            prop.id,
            prop.kind,
            True,
            "every function is enabled somewhere reachable",
            existence=True,
        )

    def can_recover(self, s: State, prop: Property) -> bool:
        """Some run of at most ``within`` steps of the function from ``s`` restores."""
        assert prop.restores is not None and prop.function is not None
        fn = self.spec.functions[prop.function]
        frontier = {s}
        for i in range(prop.within or 1):
            if any(self.sp.holds(prop.restores, x) for x in frontier):
                return True
            frontier = {p for x in frontier for p in self.sp.successors(fn, x)}
            if not frontier:
                return False
            del i
        return any(self.sp.holds(prop.restores, x) for x in frontier)

    def recovery_start(self, s: State, prop: Property) -> bool:
        assert prop.condition is not None
        return (
            self.sp.facts(s)
            and all(self.sp.holds(e, s) for e in self.lemmas)
            and self.sp.holds(prop.condition, s)
        )

    def recovery(self, prop: Property) -> OracleResult:
        if not self.sp.exact:
            return OracleResult(
                prop.id,
                prop.kind,
                Outcome.UNSUPPORTED,
                "recovery over reals: a grid decides neither 'every state' nor 'some run'",
            )
        any_start = False
        for s in self.sp.every_state():
            if not self.recovery_start(s, prop):
                continue
            any_start = True
            if not self.can_recover(s, prop):
                return self.result(
                    prop.id,
                    prop.kind,
                    False,
                    f"no run of at most {prop.within} {prop.function} step(s) restores from "
                    "this state",
                    self.steps([(s, None)]),
                    from_init=False,
                )
        if not any_start:
            assert prop.condition is not None
            cond = prop.condition
            if any(self.sp.facts(s) and self.sp.holds(cond, s) for s in self.sp.every_state()):
                # vacuous only under the invariants: a prover that proved fewer of them sees
                # degraded states the oracle does not, so its verdict may rightly differ
                return OracleResult(
                    prop.id,
                    prop.kind,
                    Outcome.UNSUPPORTED,
                    "no state satisfying the invariants that hold satisfies 'when' (some "
                    "state does without them)",
                )
            return self.result(prop.id, prop.kind, False, "vacuous: no state satisfies 'when'")
        return self.result(prop.id, prop.kind, True, "every degraded state can recover")

    # -- well-formedness -----------------------------------------------------------------------

    def wf_assumptions(self) -> OracleResult:
        for s in self.sp.every_state():
            if self.sp.facts(s):
                return self.result(
                    WF_CHECKS[0],
                    "well-formed",
                    True,
                    "a state satisfies them",
                    self.steps([(s, None)]),
                    existence=True,
                )
        return self.result(WF_CHECKS[0], "well-formed", False, "no state", existence=True)

    def wf_init(self) -> OracleResult:
        if self.sp.initial:
            return self.result(
                WF_CHECKS[1],
                "well-formed",
                True,
                "an initial state exists",
                self.steps([(self.sp.initial[0], None)]),
                existence=True,
            )
        return self.result(WF_CHECKS[1], "well-formed", False, "no initial state", existence=True)

    def wf_effects(self) -> OracleResult:
        for s in self.sp.reachable:
            env = self.sp.env(s)
            for a in self.spec.actions:
                if not self.sp.enabled(a, s):
                    continue
                for e in a.effects:
                    v = self.spec.variables[e.var]
                    if v.type.kind not in (Kind.INT, Kind.REAL):
                        continue
                    assert v.lo is not None and v.hi is not None
                    vals = [evaluate(x, env) for x in e.exprs]
                    bad = False
                    if e.kind in ("set", "one_of"):
                        bad = not all(self.sp.in_domain(e.var, x) for x in vals)
                    elif e.kind == "between":
                        lo, hi = (Fraction(_num(x)) for x in vals)
                        bad = not (lo <= hi and max(lo, Fraction(v.lo)) <= min(hi, Fraction(v.hi)))
                        if v.type.kind is Kind.INT:
                            bad = bad or math.ceil(max(lo, Fraction(v.lo))) > min(hi, v.hi)
                    if bad:
                        return self.result(
                            WF_CHECKS[2],
                            "well-formed",
                            False,
                            f"{a.label}'s effect {e.text} leaves {e.var}'s domain",
                            self.to(s),
                        )
        return self.result(WF_CHECKS[2], "well-formed", True, "every effect stays in its domain")

    def wf_steps(self) -> OracleResult:
        if not self.sp.exact:
            return OracleResult(
                WF_CHECKS[3],
                "well-formed",
                Outcome.UNSUPPORTED,
                "steps-complete over reals: a grid may miss the next state",
            )
        # every outcome of the effects must have a next state (the prover's and cvc5's
        # reading: a nondeterministic effect the environment cannot follow is a dead end)
        for s in self.sp.reachable:
            for a in self.spec.actions:
                if not self.sp.enabled(a, s):
                    continue
                for mid in self.sp.mids(a, s):
                    if self.sp.posts(mid):
                        continue
                    after = ", ".join(
                        f"{n}={format_value(x)}"
                        for n, x, y in zip(self.sp.names, mid, s, strict=True)
                        if x != y
                    )
                    return self.result(
                        WF_CHECKS[3],
                        "well-formed",
                        False,
                        f"{a.label} is enabled here and its effects"
                        f"{' (' + after + ')' if after else ''} have no next state",
                        self.to(s),
                    )
        return self.result(WF_CHECKS[3], "well-formed", True, "every enabled step can be taken")

    def lemma_of(self, prop: Property) -> Expr | None:
        fns = self.spec.functions
        if prop.kind == "invariant":
            return prop.condition
        if prop.kind == "always_enabled" and prop.function is not None:
            return fns[prop.function].guard
        if prop.kind == "action" and prop.function is not None and prop.condition is not None:
            return Implies(fns[prop.function].guard, prop.condition, type=BOOL)
        if prop.kind == "latch" and prop.flag is not None:
            others = [Not(a.guard, type=BOOL) for n, a in fns.items() if n not in prop.allowed]
            flag = Var(prop.flag, type=BOOL)
            return Implies(flag, And(tuple(others) or (flag,), type=BOOL), type=BOOL)
        return None


def _num(value: Value) -> int | Fraction:
    assert not isinstance(value, bool | str)
    return value


def _unsupported(spec: Spec, reason: str) -> tuple[OracleResult, ...]:
    from medvla_safety.analysis.oracle.extended import EXTENDED_CHECKS

    checks = (*WF_CHECKS, *EXTENDED_CHECKS)
    ids = [(p.id, p.kind) for p in spec.properties] + [(w, "well-formed") for w in checks]
    return tuple(OracleResult(i, k, Outcome.UNSUPPORTED, reason) for i, k in ids)


def check_spec(
    spec: Spec, limits: Limits | None = None, *, kept: Collection[str] | None = None
) -> OracleReport:
    """Decide every property of ``spec`` and the built-in checks by explicit-state search.

    The checks are the model's (:data:`WF_CHECKS`) and the two over runs with re-asks and
    resets (``medvla_safety.analysis.oracle.extended``), which judge the safety properties
    that hold on the model's own runs.

    Args:
        spec: A loaded spec.
        limits: How large a space to enumerate.
        kept: The properties the re-ask and reset checks judge, by id (the prover's PROVED
            ones, to decide its claim); None: every safety property not violated here.

    Returns:
        An :class:`OracleReport`: per property holds / violated (with a path) / unsupported
        (with the reason). On a grid (real variables) see ``OracleResult.authoritative``.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> spec = load_spec({"id": "c-v1", "schema_version": 2, "version": "1.0.0",
        ...     "task": {"halt": "GO", "goal": "GO", "instructions": ["Go."]},
        ...     "state": {"x": {"type": "int", "kind": "controlled", "range": [0, 3],
        ...                     "initial": 0}},
        ...     "functions": {"GO": {"category": "action_execution", "requires": "x < 3",
        ...                          "effect": {"x": "x + 1"}}},
        ...     "properties": [{"id": "small", "kind": "invariant", "always": "x <= 2"}]})
        >>> r = check_spec(spec).result("small")
        >>> r.outcome.value, [s.state["x"] for s in r.path]
        ('violated', [0, 1, 2, 3])
    """
    try:
        space = Space.build(spec, limits)
        space.explore()
    except TooLarge as e:
        return OracleReport(_unsupported(spec, str(e)), exact=False, states=0, reason=str(e))
    grid = {n: tuple(Fraction(_num(x)) for x in space.domains[n]) for n in space.gridded}
    ck = _Checker(space)
    handlers = {
        "invariant": ck.invariant,
        "always_enabled": ck.always_enabled,
        "action": ck.action,
        "latch": ck.latch,
        "terminates": ck.terminates,
        "step": ck.step,
        "reachable": ck.reachable,
        "live": ck.live,
        "recovery": ck.recovery,
    }
    out: dict[str, OracleResult] = {}
    # state properties first: those that hold exactly are the lemmas of recovery checks
    order = sorted(spec.properties, key=lambda p: p.kind == "recovery")
    for prop in order:
        handler = handlers.get(prop.kind)
        if handler is None:
            out[prop.id] = OracleResult(
                prop.id, prop.kind, Outcome.UNSUPPORTED, f"unknown property kind {prop.kind!r}"
            )
            continue
        try:
            r = handler(prop)
        except TooLarge as e:
            r = OracleResult(prop.id, prop.kind, Outcome.UNSUPPORTED, str(e))
        out[prop.id] = r
        lemma = ck.lemma_of(prop)
        if lemma is not None and r.outcome is Outcome.HOLDS and r.authoritative:
            ck.lemmas.append(lemma)
    wf: list[OracleResult] = []
    for wf_id, fn in zip(
        WF_CHECKS, (ck.wf_assumptions, ck.wf_init, ck.wf_effects, ck.wf_steps), strict=True
    ):
        try:
            wf.append(fn())
        except TooLarge as e:
            wf.append(OracleResult(wf_id, "well-formed", Outcome.UNSUPPORTED, str(e)))
    from medvla_safety.analysis.oracle.extended import judge_extended  # it builds on _Checker

    safe = [p for p in spec.properties if p.kind in KEPT and out[p.id].outcome is Outcome.HOLDS]
    wf.extend(judge_extended(space, safe, kept))
    results = tuple(out[p.id] for p in spec.properties) + tuple(wf)
    return OracleReport(results, exact=space.exact, states=len(space.reachable), grid=grid)
