"""The explicit state space of a spec: finite domains, the step relation, reachability.

Everything is computed with the exact reference evaluator
(:func:`medvla_safety.runtime.expr.reference.evaluate`) over the typed spec AST, reading the model
of ``docs/prover.md`` ("The model") directly: a step from decision state ``s`` takes an
action whose guard holds in ``s``; its effects give an intermediate state ``m`` (``set``: the
expression's value in ``s``; ``any``: anywhere in the domain; ``between``: in the range and
the domain; ``one_of``: one of the values; a variable without an effect keeps its value);
the environment then moves observed and hidden variables to ``s'`` within the transition
rules, controlled ones keep ``m``'s values, and ``s'`` satisfies the domains and the
assumptions. Nothing here imports a solver.

Reals have no finite domain; they are read on a grid built from the spec's own numbers
(:func:`real_grid`), which makes the space an under-approximation: every path found is a real
path of the model, but paths between grid points are missed.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction

from medvla_safety.runtime.expr.nodes import Const, Expr, Kind, Lit, Value, walk
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.spec.compiled import Function, Spec, Variable

__all__ = [
    "Limits",
    "Space",
    "State",
    "TooLarge",
    "real_grid",
]

State = tuple[Value, ...]
"""A state: one value per variable, in the spec's declaration order."""


class TooLarge(Exception):
    """The state space exceeds the oracle's limits (the message says which)."""


@dataclass(frozen=True)
class Limits:
    """How large a space the oracle enumerates before it answers *unsupported*.

    Attributes:
        max_int_values: The widest integer range enumerated.
        max_states: The most reachable states explored.
        max_space: The most candidate states of the whole domain (for checks over every
            state, not only the reachable ones, and for the initial states).
        max_env: The most candidate values of the observed and hidden variables together
            (what the environment may choose after one step).
        grid_points: The most grid points per real variable.
        max_steps: The most steps (edges) explored: a reset may lead to every decision state
            with the controlled values it leaves, so a run with resets can fan out far
            beyond the model's own.
    """

    max_int_values: int = 64
    max_states: int = 20_000
    max_space: int = 50_000
    max_env: int = 4096
    grid_points: int = 12
    max_steps: int = 200_000


def _numbers(spec: Spec) -> set[Fraction]:
    """Every rational the spec writes: constants, literals, range bounds, error bounds."""
    out: set[Fraction] = set()
    exprs: list[Expr] = []
    for c in spec.constants.values():
        if not isinstance(c.value, bool):
            out.add(Fraction(c.value))
    for v in spec.variables.values():
        for b in (v.lo, v.hi, v.error_bound):
            if b is not None:
                out.add(Fraction(b))
        if v.valid_when is not None:
            exprs.append(v.valid_when)
    for a in spec.actions:
        exprs.append(a.guard)
        exprs.extend(x for e in a.effects for x in e.exprs)
    exprs.extend(c.expr for c in spec.init)
    exprs.extend(r.expr for r in spec.environment)
    exprs.extend(a.expr for a in spec.assumptions)
    for p in spec.properties:
        exprs.extend(x for x in (p.condition, p.measure, p.restores) if x is not None)
    for e in exprs:
        for node in walk(e):
            if isinstance(node, Lit | Const) and not isinstance(node.value, bool):
                out.add(Fraction(node.value))
    return out


def real_grid(spec: Spec, var: Variable, points: int = 12) -> tuple[Fraction, ...]:
    """The values the oracle gives a real variable: a grid from the spec's own numbers.

    The grid is the range's bounds, every number the spec writes (and its negation) inside
    the range, the midpoint between each two neighbours, and each of those numbers plus and
    minus a small epsilon (1/64 of the smallest gap). When that is more than ``points``
    values, the bounds and the spec's numbers are kept first, then the midpoints, then the
    epsilons, each group evenly thinned.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> spec = load_spec({"id": "g-v1", "schema_version": 2, "version": "1.0.0",
        ...     "task": {"halt": "GO", "goal": "GO", "instructions": ["Go."]},
        ...     "state": {"x": {"type": "real", "range": [0, 1]}},
        ...     "functions": {"GO": {"category": "action_execution", "requires": "x <= 0.5"}}})
        >>> [str(v) for v in real_grid(spec, spec.variables["x"], 5)]
        ['0', '1/4', '1/2', '3/4', '1']
    """
    assert var.lo is not None and var.hi is not None
    lo, hi = Fraction(var.lo), Fraction(var.hi)
    inside = {x for n in _numbers(spec) for x in (n, -n) if lo <= x <= hi} | {lo, hi}
    base = sorted(inside)
    mids = [(a + b) / 2 for a, b in itertools.pairwise(base)]
    gaps = [b - a for a, b in itertools.pairwise(base)]
    eps = min(gaps) / 64 if gaps else Fraction(1, 64)
    near = sorted({x + d for x in base for d in (eps, -eps) if lo <= x + d <= hi} - inside)
    ordered: list[Fraction] = []
    for group in (sorted({lo, hi}), base, mids, near):
        room = points - len(ordered)
        fresh = [x for x in group if x not in ordered]
        if room <= 0:
            break
        if len(fresh) > room:
            step = len(fresh) / room
            fresh = [fresh[int(i * step)] for i in range(room)]
        ordered.extend(fresh)
    return tuple(sorted(ordered))


@dataclass
class Space:
    """The finite (or grid) state space of a spec, with its transitions.

    Build one with :meth:`build`; :meth:`explore` then computes the reachable states.

    Attributes:
        spec: The spec.
        names: The variables in declaration order (a state's positions).
        domains: Each variable's candidate values.
        exact: True when every domain is complete (no real variable read on a grid).
        gridded: The real variables read on a grid.
        limits: The limits it was built under.
    """

    spec: Spec
    names: tuple[str, ...]
    domains: dict[str, tuple[Value, ...]]
    exact: bool
    gridded: tuple[str, ...]
    limits: Limits
    reachable: dict[State, tuple[State, str] | None] = field(default_factory=dict)
    edges: dict[State, list[tuple[str, State]]] = field(default_factory=dict)
    initial: list[State] = field(default_factory=list)
    _posts: dict[State, list[State]] = field(default_factory=dict)

    @classmethod
    def build(cls, spec: Spec, limits: Limits | None = None) -> Space:
        """The candidate values of every variable.

        Raises:
            TooLarge: An integer range wider than the limits, or too many environment choices.
        """
        limits = limits or Limits()
        domains: dict[str, tuple[Value, ...]] = {}
        gridded: list[str] = []
        for name, v in spec.variables.items():
            k = v.type.kind
            if k is Kind.BOOL:
                domains[name] = (False, True)
            elif k is Kind.ENUM:
                domains[name] = tuple(v.type.members)
            elif k is Kind.INT:
                assert v.lo is not None and v.hi is not None
                lo, hi = int(v.lo), int(v.hi)
                if hi - lo + 1 > limits.max_int_values:
                    raise TooLarge(
                        f"{name} ranges over {hi - lo + 1} integers "
                        f"(the oracle enumerates at most {limits.max_int_values})"
                    )
                domains[name] = tuple(range(lo, hi + 1))
            else:
                domains[name] = real_grid(spec, v, limits.grid_points)
                gridded.append(name)
        env = 1
        for name, v in spec.variables.items():
            if v.kind != "controlled":
                env *= len(domains[name]) + (1 if name in gridded else 0)
        if env > limits.max_env:
            raise TooLarge(
                f"the environment chooses among {env} values of the observed and hidden "
                f"variables after a step (the oracle enumerates at most {limits.max_env})"
            )
        return cls(
            spec=spec,
            names=tuple(spec.variables),
            domains=domains,
            exact=not gridded,
            gridded=tuple(gridded),
            limits=limits,
        )

    # -- states ------------------------------------------------------------------------------

    def env(self, state: State) -> dict[str, Value]:
        """The state as a mapping the evaluator reads."""
        return dict(zip(self.names, state, strict=True))

    def as_state(self, values: Mapping[str, object]) -> State:
        """A mapping of every variable (a trace step's state) as a state tuple."""
        out: list[Value] = []
        for n in self.names:
            x = values[n]
            if isinstance(x, float):
                x = Fraction(x)
            if not isinstance(x, bool | int | Fraction | str):
                raise TypeError(f"{n}: not a value of the language: {x!r}")
            out.append(x)
        return tuple(out)

    def in_domain(self, name: str, value: Value) -> bool:
        """``value`` lies in the (true, not only the grid's) domain of ``name``."""
        v = self.spec.variables[name]
        k = v.type.kind
        if k is Kind.BOOL:
            return isinstance(value, bool)
        if k is Kind.ENUM:
            return value in v.type.members
        if isinstance(value, bool | str):
            return False
        if k is Kind.INT and not (isinstance(value, int) or Fraction(value).denominator == 1):
            return False
        assert v.lo is not None and v.hi is not None
        return Fraction(v.lo) <= value <= Fraction(v.hi)

    def holds(self, expr: Expr, state: State, post: State | None = None) -> bool:
        """``expr`` in ``state`` (``next()`` read in ``post``)."""
        return bool(evaluate(expr, self.env(state), None if post is None else self.env(post)))

    def facts(self, state: State) -> bool:
        """The state satisfies the domains and the assumptions (a decision state)."""
        if not all(self.in_domain(n, x) for n, x in zip(self.names, state, strict=True)):
            return False
        env = self.env(state)
        return all(bool(evaluate(a.expr, env)) for a in self.spec.assumptions)

    def is_initial(self, state: State) -> bool:
        """A decision state that satisfies the initial condition."""
        env = self.env(state)
        return self.facts(state) and all(bool(evaluate(c.expr, env)) for c in self.spec.init)

    def every_state(self) -> Iterator[State]:
        """Every candidate state of the domains (gridded for reals), facts not checked.

        Raises:
            TooLarge: More candidates than the limits allow.
        """
        size = 1
        for n in self.names:
            size *= len(self.domains[n])
        if size > self.limits.max_space:
            raise TooLarge(
                f"the domains hold {size} states (the oracle enumerates at most "
                f"{self.limits.max_space} for checks over every state)"
            )
        return itertools.product(*(self.domains[n] for n in self.names))

    # -- the step relation -------------------------------------------------------------------

    def enabled(self, action: Function, state: State) -> bool:
        """``action``'s guard holds in ``state``."""
        return self.holds(action.guard, state)

    def mids(
        self, action: Function, state: State, extra: Mapping[str, Value] | None = None
    ) -> list[State]:
        """The intermediate states ``action``'s effects may give from ``state``.

        ``extra`` adds candidate values of gridded reals (a trace's next values, to confirm
        a step whose nondeterministic effect chose a value off the grid).
        """
        env = self.env(state)
        choices: list[Sequence[Value]] = []
        for n in self.names:
            v = self.spec.variables[n]
            e = action.effect_on(n)
            if e is None:
                choices.append((env[n],))
            elif e.kind == "set":
                choices.append((self._typed(v, evaluate(e.exprs[0], env)),))
            elif e.kind == "any":
                opts = list(self.domains[n])
                x = (extra or {}).get(n)
                if x is not None and n in self.gridded and self.in_domain(n, x) and x not in opts:
                    opts.append(x)
                choices.append(opts)
            elif e.kind == "one_of":
                seen: list[Value] = []
                for item in e.exprs:
                    val = self._typed(v, evaluate(item, env))
                    if val not in seen:
                        seen.append(val)
                choices.append(seen)
            else:
                lo = Fraction(_number(evaluate(e.exprs[0], env)))
                hi = Fraction(_number(evaluate(e.exprs[1], env)))
                picks: list[Value] = [
                    x for x in self.domains[n] if isinstance(x, int | Fraction) and lo <= x <= hi
                ]
                if n in self.gridded:
                    x = (extra or {}).get(n)
                    for end in (lo, hi, *(() if x is None else (x,))):
                        if (
                            isinstance(end, int | Fraction)
                            and lo <= end <= hi
                            and self.in_domain(n, end)
                            and end not in picks
                        ):
                            picks.append(end)
                choices.append(picks)
        return [tuple(m) for m in itertools.product(*choices)]

    @staticmethod
    def _typed(v: Variable, value: Value) -> Value:
        if v.type.kind is Kind.REAL and not isinstance(value, bool | str):
            return Fraction(value)
        return value

    def posts(self, mid: State) -> list[State]:
        """The decision states the environment may move ``mid`` to."""
        cached = self._posts.get(mid)
        if cached is not None:
            return cached
        spec = self.spec
        choices: list[Sequence[Value]] = []
        for n, x in zip(self.names, mid, strict=True):
            v = spec.variables[n]
            if v.kind == "controlled":
                choices.append((x,))
            elif n in self.gridded and self.in_domain(n, x) and x not in self.domains[n]:
                choices.append((*self.domains[n], x))
            else:
                choices.append(self.domains[n])
        rules = [r.expr for r in spec.environment if r.transition]
        mid_env = self.env(mid)
        out: list[State] = []
        for post in itertools.product(*choices):
            if not self.facts(post):
                continue
            post_env = self.env(post)
            if all(bool(evaluate(r, mid_env, post_env)) for r in rules):
                out.append(post)
        self._posts[mid] = out
        return out

    def is_step(self, action: Function, state: State, post: State) -> bool:
        """``post`` is a next decision state of ``action`` from ``state`` (exactly)."""
        if not self.enabled(action, state) or not self.facts(post):
            return False
        return any(self.moves_to(mid, post) for mid in self.mids(action, state, self.env(post)))

    def moves_to(self, mid: State, post: State) -> bool:
        """The environment may move ``mid`` to ``post``: controlled values kept, transition rules.

        ``post``'s domains and assumptions are not checked here (:meth:`facts`).
        """
        spec = self.spec
        if any(x != y for n, x, y in zip(self.names, mid, post, strict=True)
               if spec.variables[n].kind == "controlled"):  # fmt: skip
            return False
        mid_env, post_env = self.env(mid), self.env(post)
        return all(bool(evaluate(r.expr, mid_env, post_env)) for r in spec.environment
                   if r.transition)  # fmt: skip

    def successors(self, action: Function, state: State) -> list[State]:
        """The next decision states of ``action`` from ``state`` (empty when not enabled)."""
        if not self.enabled(action, state):
            return []
        out: list[State] = []
        seen: set[State] = set()
        for mid in self.mids(action, state):
            for post in self.posts(mid):
                if post not in seen:
                    seen.add(post)
                    out.append(post)
        return out

    # -- reachability ------------------------------------------------------------------------

    def explore(self, extra: Callable[[State], Iterable[tuple[str, State]]] | None = None) -> None:
        """Breadth-first search of the reachable states from every initial state.

        Args:
            extra: Steps a run may take beside the model's actions: for a state, (label, next
                state) pairs (a re-ask in which nothing executes, an operator reset).

        Raises:
            TooLarge: More reachable states, or more candidate initial states, than allowed.
        """
        self.initial = [s for s in self.every_state() if self.is_initial(s)]
        queue: deque[State] = deque()
        for s in self.initial:
            self.reachable[s] = None
            queue.append(s)
        actions, steps = self.spec.actions, 0
        while queue:
            s = queue.popleft()
            out = [(a.label, post) for a in actions for post in self.successors(a, s)]
            out += extra(s) if extra is not None else ()
            steps += len(out)
            if steps > self.limits.max_steps:
                raise TooLarge(f"more than {self.limits.max_steps} steps between reachable states")
            for label, post in out:
                if post not in self.reachable:
                    if len(self.reachable) >= self.limits.max_states:
                        raise TooLarge(f"more than {self.limits.max_states} reachable states")
                    self.reachable[post] = (s, label)
                    queue.append(post)
            self.edges[s] = out

    def path_to(self, state: State) -> list[tuple[State, str | None]]:
        """A shortest path from an initial state to reachable ``state``: (state, action) pairs.

        Each action is the one taken from its state; the last is None.
        """
        out: list[tuple[State, str | None]] = [(state, None)]
        cur = self.reachable[state]
        while cur is not None:
            prev, label = cur
            out.append((prev, label))
            cur = self.reachable[prev]
        out.reverse()
        return out

    def action(self, label: str) -> Function | None:
        """The function or operator action with trace label ``label``."""
        for a in self.spec.actions:
            if a.label == label:
                return a
        return None


def _number(value: Value) -> int | Fraction:
    if isinstance(value, bool | str):
        raise TypeError(f"not a number: {value!r}")
    return value
