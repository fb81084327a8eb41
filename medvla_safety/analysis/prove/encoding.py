"""The spec as a transition system in Z3.

A step from decision state ``s_i`` takes an action ``a_i`` (a function or operator action)
whose guard holds in ``s_i``; its effects give an intermediate state ``m_i``; the
environment then moves the observed and hidden variables to ``s_{i+1}`` within the declared
rules, while controlled variables stay as the effects left them. Every decision state
satisfies the variables' domains and the assumptions (perception bounds, state-only rules).

Named parts (guard clauses, environment rules, assumptions, initial clauses, lemmas) are
asserted behind tracking literals, so an unsat core names the parts a proof relied on.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from fractions import Fraction
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.runtime.expr import z3_terms
from medvla_safety.runtime.expr.nodes import Expr, Kind
from medvla_safety.runtime.expr.to_z3 import EnumSorts, literal, to_z3
from medvla_safety.runtime.spec.compiled import Function, Spec, Variable

__all__ = ["MEASURED_AFTER", "Encoding", "Named"]

Named = tuple[str | None, Any]

MEASURED_AFTER = "time:measured-after-last-action"
"""The time model's part the gate enforces: a judged state was measured after the previous
function finished (its declared duration + clock skew, or the completion the plant reports)."""
"""A constraint and the name it is tracked under (None: always asserted, never in cores)."""


class Encoding:
    """Z3 terms for the states, actions and steps of one spec.

    Args:
        spec: The spec to encode.
        like: Share this encoding's context, enum sorts and action labels, so terms of two
            specs with the same variables and actions can be compared (mutation analysis'
            equivalence checks); the same names then denote the same terms.
    """

    def __init__(self, spec: Spec, *, like: Encoding | None = None) -> None:
        self.spec = spec
        labels = [a.label for a in spec.actions]
        self.ctx: Any
        self.enums: EnumSorts
        self.label_sort: Any
        self.label_of: dict[str, Any]
        if like is not None:
            if [a.label for a in like.spec.actions] != labels:
                raise ValueError("a shared encoding needs the same actions")
            self.ctx, self.enums = like.ctx, like.enums
            self.label_sort, self.label_of = like.label_sort, like.label_of
        else:
            # A context of its own: proofs do not depend on what else ran in this process,
            # and several provers may run in parallel threads.
            self.ctx = z3.Context()
            self.enums = EnumSorts(self.ctx)
            self.label_sort, consts = z3.EnumSort("Action", labels, ctx=self.ctx)
            self.label_of = dict(zip(labels, consts, strict=True))
        self.true = z3.BoolVal(True, self.ctx)
        self.tracks: dict[str, Any] = {}
        self._terms: dict[tuple[str, str], dict[str, Any]] = {}
        self._labels: dict[str, Any] = {}
        # translations already made, by the identity of the expression and the state terms
        # (each entry keeps its keys alive, so an id is never reused while it is cached)
        self._translated: dict[tuple[int, int, int], tuple[Any, ...]] = {}
        self._memos: dict[tuple[int, int], tuple[Any, Any, dict[int, Any]]] = {}
        self._made: dict[tuple[Any, ...], tuple[tuple[Any, ...], Any]] = {}

    # ---- names and terms ------------------------------------------------------------------
    def track(self, name: str) -> Any:
        """The tracking literal of a named part (created on first use)."""
        lit = self.tracks.get(name)
        if lit is None:
            lit = z3.Bool(f"track|{name}", self.ctx)
            self.tracks[name] = lit
        return lit

    def _sort(self, v: Variable) -> Any:
        k = v.type.kind
        if k is Kind.BOOL:
            return z3.BoolSort(self.ctx)
        if k is Kind.INT:
            return z3.IntSort(self.ctx)
        if k is Kind.REAL:
            return z3.RealSort(self.ctx)
        return self.enums.sort(v.type)

    def vars(self, tag: str) -> dict[str, Any]:
        """The state-variable terms of the state tagged ``tag`` (``s0``, ``m3``, ``i2``…)."""
        key = ("state", tag)
        if key not in self._terms:
            self._terms[key] = {
                n: z3.Const(f"{n}@{tag}", self._sort(v)) for n, v in self.spec.variables.items()
            }
        return self._terms[key]

    def label(self, tag: str) -> Any:
        """The action taken from the state tagged ``tag``."""
        if tag not in self._labels:
            self._labels[tag] = z3.Const(f"action@{tag}", self.label_sort)
        return self._labels[tag]

    def term(self, expr: Expr, now: dict[str, Any], nxt: dict[str, Any] | None = None) -> Any:
        """Translate ``expr`` over state terms ``now`` (and ``nxt`` for ``next(x)``).

        A translation is made once per expression and state-term mappings (by identity; the
        mappings are not changed after use); Z3 shares equal terms, so the cached term is the
        one a second translation would give.
        """
        key = (id(expr), id(now), id(nxt))
        hit = self._translated.get(key)
        if hit is not None and hit[0] is expr and hit[1] is now and hit[2] is nxt:
            return hit[3]
        states = (id(now), id(nxt))
        memo = self._memos.get(states)
        if memo is None or memo[0] is not now or memo[1] is not nxt:
            memo = self._memos[states] = (now, nxt, {})

        def lookup(name: str, is_next: bool) -> Any:
            if is_next:
                if nxt is None:
                    raise KeyError(f"next({name}) outside a step")
                return nxt[name]
            return now[name]

        term = to_z3(expr, lookup, self.enums, memo[2])
        self._translated[key] = (expr, now, nxt, term)
        return term

    def _once(self, what: str, args: tuple[Any, ...], make: Callable[[], Any]) -> Any:
        """``make()`` for these arguments, made once (by their identity, kept alive)."""
        key = (what, *map(id, args))
        hit = self._made.get(key)
        if hit is None or any(a is not b for a, b in zip(hit[0], args, strict=True)):
            hit = self._made[key] = (args, make())
        return hit[1]

    # ---- constraints ----------------------------------------------------------------------
    def conj(self, items: Iterable[Any]) -> Any:
        """The conjunction of ``items`` (true when empty), in this encoding's context."""
        xs = list(items)
        return z3_terms.conj(xs, self.ctx) if xs else self.true

    def disj(self, items: Iterable[Any]) -> Any:
        """The disjunction of ``items`` (false when empty), in this encoding's context."""
        xs = list(items)
        return z3_terms.disj(xs, self.ctx) if xs else z3.BoolVal(False, self.ctx)

    def boolean(self, name: str) -> Any:
        """A fresh Boolean constant in this encoding's context."""
        return z3.Bool(name, self.ctx)

    def in_domain(self, v: Variable, x: Any) -> Any:
        """``x`` lies in the domain of ``v``."""
        if v.lo is None or v.hi is None:
            return self.true
        lo = literal(v.lo if v.type.kind is Kind.INT else Fraction(v.lo), v.type, self.enums)
        hi = literal(v.hi if v.type.kind is Kind.INT else Fraction(v.hi), v.type, self.enums)
        return z3_terms.conj([lo <= x, x <= hi], self.ctx)

    def domain(self, s: dict[str, Any]) -> list[Any]:
        """Domain constraints of every numeric variable in state ``s``."""
        return [self.in_domain(v, s[n]) for n, v in self.spec.variables.items() if v.lo is not None]

    def assumptions(self, s: dict[str, Any]) -> list[Named]:
        """The assumptions every decision state satisfies."""
        return [(f"assume:{a.id}", self.term(a.expr, s)) for a in self.spec.assumptions]

    @staticmethod
    def domain_name(v: Variable) -> str | None:
        """The tracking name of ``v``'s domain: hidden variables' domains are assumptions.

        The gate checks that observed and controlled values lie in their domains; nothing
        checks a hidden variable's, so a proof that needs one names it in its core.
        """
        return f"assume:domain:{v.name}" if v.kind == "hidden" else None

    def state_facts(self, s: dict[str, Any]) -> list[Named]:
        """Domains and assumptions of a decision state (hidden domains tracked by name)."""
        return list(self._once("facts", (s,), lambda: self._state_facts(s)))

    def _state_facts(self, s: dict[str, Any]) -> list[Named]:
        domains: list[Named] = [
            (self.domain_name(v), self.in_domain(v, s[n]))
            for n, v in self.spec.variables.items()
            if v.lo is not None
        ]
        return domains + self.assumptions(s)

    def init(self, s: dict[str, Any]) -> list[Named]:
        """The initial condition on state ``s``."""
        return [(f"init:{c.id}", self.term(c.expr, s)) for c in self.spec.init]

    def guard_clauses(self, action: Function, s: dict[str, Any]) -> list[tuple[str, Any]]:
        """The clauses of ``action``'s guard in state ``s``, each by name."""
        return [(f"guard:{action.label}.{c.id}", self.term(c.expr, s)) for c in action.clauses]

    def guard(self, action: Function, s: dict[str, Any]) -> Any:
        """``action``'s guard in state ``s`` as one term."""
        return self.term(action.guard, s)

    def effects(self, pre: dict[str, Any], act: Any, mid: dict[str, Any]) -> list[Named]:
        """What the chosen action ``act`` does: ``pre`` → ``mid``."""
        return list(self._once("effects", (pre, act, mid), lambda: self._effects(pre, act, mid)))

    def _effects(self, pre: dict[str, Any], act: Any, mid: dict[str, Any]) -> list[Named]:
        out: list[Named] = []
        for name, v in self.spec.variables.items():
            chain = pre[name]
            nondet: list[Any] = []
            for action in reversed(self.spec.actions):
                e = action.effect_on(name)
                if e is None:
                    continue
                is_a = act == self.label_of[action.label]
                if e.kind == "set":
                    value = self.term(e.exprs[0], pre)
                    if v.type.kind is Kind.REAL and z3.is_int(value):
                        value = z3.ToReal(value)
                    chain = z3.If(is_a, value, chain)
                    continue
                nondet.append(is_a)
                if e.kind in ("any", "between"):
                    domain = z3_terms.implies(is_a, self.in_domain(v, mid[name]))
                    out.append((self.domain_name(v), domain))
                if e.kind == "between":
                    lo, hi = (self.term(x, pre) for x in e.exprs)
                    between = z3_terms.conj([lo <= mid[name], mid[name] <= hi], self.ctx)
                    out.append((None, z3_terms.implies(is_a, between)))
                elif e.kind == "one_of":
                    options = [mid[name] == self.term(x, pre) for x in e.exprs]
                    out.append((None, z3_terms.implies(is_a, z3_terms.disj(options, self.ctx))))
            if nondet:
                unset = z3_terms.negate(z3_terms.disj(nondet, self.ctx))
                out.append((None, z3_terms.implies(unset, mid[name] == chain)))
            else:
                out.append((None, mid[name] == chain))
        return out

    def environment(self, mid: dict[str, Any], post: dict[str, Any]) -> list[Named]:
        """What may change between decisions: ``mid`` → ``post``."""
        return list(self._once("environment", (mid, post), lambda: self._environment(mid, post)))

    def _environment(self, mid: dict[str, Any], post: dict[str, Any]) -> list[Named]:
        out: list[Named] = []
        for name, v in self.spec.variables.items():
            if v.kind == "controlled":
                out.append((None, post[name] == mid[name]))
        for rule in self.spec.environment:
            if rule.transition:
                out.append((f"env:{rule.id}", self.term(rule.expr, mid, post)))
        return out

    def step(self, pre_tag: str, mid_tag: str, post_tag: str) -> list[Named]:
        """Every constraint of one step, ``pre`` → ``post`` (post's state facts included)."""
        pre, mid, post = self.vars(pre_tag), self.vars(mid_tag), self.vars(post_tag)
        act = self.label(pre_tag)
        out: list[Named] = []
        for action in self.spec.actions:
            is_a = act == self.label_of[action.label]
            for name, clause in self.guard_clauses(action, pre):
                out.append((name, z3_terms.implies(is_a, clause)))
        out.extend(self.effects(pre, act, mid))
        out.extend(self.environment(mid, post))
        out.extend(self.state_facts(post))
        return out

    def successor(
        self, action: Function, pre: dict[str, Any], mid: dict[str, Any], post: dict[str, Any]
    ) -> tuple[list[Any], Any]:
        """``action``'s step ``pre`` → ``post`` (guard aside), with ``mid`` solved where known.

        Returns the intermediate terms its nondeterministic effects choose (to be bound by
        an ``exists``) and the constraint: the effects, the environment and ``post``'s state
        facts, every intermediate value the action determines substituted.
        """
        label = self.label_of[action.label]
        body = self.conj(
            [c for _, c in self.effects(pre, label, mid)]
            + [c for _, c in self.environment(mid, post)]
            + [c for _, c in self.state_facts(post)]
        )
        free, known = [], []
        for name, v in self.spec.variables.items():
            e = action.effect_on(name)
            if e is None:
                known.append((mid[name], pre[name]))
            elif e.kind == "set":
                value = self.term(e.exprs[0], pre)
                if v.type.kind is Kind.REAL and z3.is_int(value):
                    value = z3.ToReal(value)
                known.append((mid[name], value))
            else:
                free.append(mid[name])
        return free, z3.substitute(body, *known) if known else body

    def execution(
        self, function: str, s: dict[str, Any], tag: str
    ) -> tuple[dict[str, Any], list[Named]]:
        """The true state at some instant of ``function``'s execution after decision state ``s``.

        The window (the spec's ``time:`` section, exact rationals): the state was measured
        ``age`` seconds before the decision as the gate's clock sees it (``age`` at most the
        gate's limit, ``time:max-state-age``), the clocks disagree by at most the skew
        (``assume:time:clock-skew``), the real age is not negative, and the execution has run
        for at most its duration (``assume:time:duration:F``). The state was measured after
        the previous function finished (``time:measured-after-last-action``, which the gate
        enforces): no other execution overlaps the window, so each drifting hidden variable
        has its value in ``s`` at the measurement, and then lies within its rate times the
        time elapsed of it (``assume:time:drift:x``); every other variable keeps its value in
        ``s``.

        Returns:
            The state terms at that instant (fresh terms for the drifting variables), and the
            named constraints of the window.
        """
        timing = self.spec.timing
        assert timing is not None
        ctx = self.ctx

        def q(value: Fraction) -> Any:
            return z3.Q(value.numerator, value.denominator, ctx)

        age = z3.Real(f"exec|{tag}|age", ctx)
        skew = z3.Real(f"exec|{tag}|skew", ctx)
        run = z3.Real(f"exec|{tag}|run", ctx)
        zero = z3.RealVal(0, ctx)
        elapsed = age + skew + run
        named: list[Named] = [
            ("time:max-state-age", age <= q(timing.max_state_age_s)),
            ("assume:time:clock-skew", skew <= q(timing.max_clock_skew_s)),
            (None, age + skew >= zero),
            (None, run >= zero),
            (f"assume:time:duration:{function}", run <= q(timing.duration_s[function])),
        ]
        x = dict(s)
        for name, rate in timing.drift_per_s.items():
            v = self.spec.variables[name]
            moved = z3.Const(f"exec|{tag}|{name}", self._sort(v))
            # its value when the state was measured: the decision state's, since the previous
            # function had finished by then (a state measured during it, e.g. while a homing
            # moved the stage, would say nothing of the value the window starts from)
            measured = z3.Const(f"exec|{tag}|measured|{name}", self._sort(v))
            named.append((MEASURED_AFTER, measured == s[name]))
            diff = moved - measured
            bound = q(rate) * elapsed
            named.append((f"assume:time:drift:{name}", z3.And(diff <= bound, -diff <= bound)))
            x[name] = moved
        return x, named

    def assert_named(self, solver: Any, named: Iterable[Named], guard: Any = None) -> None:
        """Add constraints to ``solver``, behind their tracking literals (and ``guard``)."""
        for name, c in named:
            body = c if name is None else z3_terms.implies(self.track(name), c)
            z3_terms.add(solver, body if guard is None else z3_terms.implies(guard, body))

    # ---- reading models -------------------------------------------------------------------
    def value(self, model: Any, term: Any, v: Variable) -> object:
        """A variable's value in ``model`` as a language value."""
        x = model.eval(term, model_completion=True)
        k = v.type.kind
        if k is Kind.BOOL:
            return bool(z3.is_true(x))
        if k is Kind.INT:
            return int(x.as_long())
        if k is Kind.REAL:
            return Fraction(x.as_fraction())
        return str(x.decl().name())

    def state_values(self, model: Any, tag: str) -> dict[str, object]:
        """Every variable of the state tagged ``tag`` in ``model``."""
        terms = self.vars(tag)
        return {n: self.value(model, terms[n], v) for n, v in self.spec.variables.items()}

    def label_value(self, model: Any, tag: str) -> str:
        """The action taken from ``tag`` in ``model``."""
        return str(model.eval(self.label(tag), model_completion=True).decl().name())
