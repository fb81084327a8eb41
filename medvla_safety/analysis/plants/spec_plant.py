"""A plant for every spec: the state moves by the spec's effects and environment rules.

:class:`SpecPlant` implements :class:`~medvla_safety.runtime.loop.Plant` from the spec alone (pure
Python, the spec's own expression evaluator, seeded):

* **State.** It keeps a value for every variable: the controlled ones (from their
  ``initial``, then the functions' effects, as the loop computes them), the *free* ones
  (hidden variables, and observed ones that measure nothing: their measurement is their true
  value) and the *measured* ones (observed variables with ``measures: H``).
* **Perception.** A measured variable is its hidden variable plus noise drawn uniformly within
  ``error_bound`` (times the ``noise`` option), clamped into its domain, whenever its
  ``valid_when`` holds; when it does not hold, perception is not calibrated and the measurement
  is drawn anywhere in the domain.
* **Start.** :meth:`SpecPlant.reset` draws the free variables uniformly within their domains
  and keeps the first draw where the spec's ``init`` clauses and its assumptions hold.
* **A step.** :meth:`SpecPlant.execute` applies the function's effects to the state before
  the step (``set``: the expression; ``any``: anywhere in the domain; ``between`` and
  ``one_of``: a uniform draw among the values they allow). The environment then moves the free
  variables to the next decision state: each number moves by up to ``step`` x its range, each
  bool flips and each enum changes with probability ``step``. A candidate is kept when every
  environment rule (``next(x)`` read from the candidate, ``x`` from the state after the
  effects) and every assumption holds; otherwise the variables the failing rules read have
  their move halved and a new candidate is drawn (the effects' draws too). The last try stays
  where the effects left the state. After ``max_tries`` the plant fails closed with
  :class:`SpecPlantError`, naming the rules that never held, rather than looping.
* **Faults.** The spec's ``task.faults`` are the faults it injects. From its start cycle on, a
  fault moves the variables it names (for a measured one, the hidden variable it measures) by
  up to ``magnitude`` x the range per step, and at its start cycle it first tries to flip its
  bools and change its enums, always within the environment rules.
* **Truth.** Every observation and execution reports the true values of the hidden and the
  free observed variables, so the loop judges executed functions on ground truth.

It renders no images. It is not a model of any real procedure: a goal that needs a narrow
region of a wide domain (the implantation's alignment) is rarely reached, since an ``any``
effect lands anywhere in the domain.

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> plant = SpecPlantFactory(spec)(())
    >>> obs = plant.reset(seed=1)
    >>> sorted(obs.measured) == sorted(v.name for v in spec.variables.values()
    ...                                if v.kind == "observed")
    True
    >>> plant.execute("E_STOP").ok, plant.observe().measured["estop_latched"]
    (True, True)
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from medvla_safety.errors import MedVLAError, closest
from medvla_safety.runtime.expr.nodes import Expr, Kind, Var, walk
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.loop import ExecutionResult, Observation

__all__ = ["SpecPlant", "SpecPlantError", "SpecPlantFactory"]

_OPTIONS = {"step": 0.05, "noise": 1.0, "max_tries": 64}


class SpecPlantError(MedVLAError):
    """The spec plant cannot go on: no state within the spec's rules was found, or a bad option."""


@dataclass(frozen=True)
class _Rule:
    id: str
    expr: Expr
    transition: bool
    reads_next: frozenset[str]
    reads_now: frozenset[str]


def _reads(expr: Expr) -> tuple[frozenset[str], frozenset[str]]:
    nodes = [n for n in walk(expr) if isinstance(n, Var)]
    return (
        frozenset(n.name for n in nodes if n.next),
        frozenset(n.name for n in nodes if not n.next),
    )


def _holds(expr: Expr, env: Mapping[str, object], next_env: Mapping[str, object] | None) -> bool:
    try:
        return bool(evaluate(expr, env, next_env))
    except (TypeError, KeyError, ZeroDivisionError, ValueError):
        return False


class SpecPlant:
    """A plant that follows one spec's effects, environment rules and perception bounds.

    Build it through :class:`SpecPlantFactory` (``--plant spec``); see the module docs for
    how it moves.

    Args:
        spec: The loaded spec.
        faults: :class:`~medvla_safety.analysis.fuzz.scenario.FaultSpec` entries of the spec's
            ``task.faults`` vocabulary.
        step: How far the environment moves the state per step (a fraction of each range,
            and the chance a bool flips or an enum changes), in ``[0, 1]``.
        noise: The share of each perception bound the measurement noise uses, in ``[0, 1]``.
        max_tries: Candidates drawn per step (and for the start) before it gives up.
        clock: The clock of the observations' timestamps.
    """

    def __init__(
        self,
        spec: Any,
        faults: tuple[Any, ...] = (),
        *,
        step: float = 0.05,
        noise: float = 1.0,
        max_tries: int = 64,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.spec = spec
        self.faults = tuple(faults)
        self.step_size = float(step)
        self.noise = float(noise)
        self.max_tries = int(max_tries)
        self.clock = clock
        self.rng = random.Random(0)
        self.steps = 0
        self.state: dict[str, Any] = {}
        """Every variable's value now (the true ones, the measured ones, the controlled ones)."""
        self.after: dict[str, Any] = {}
        """The state right after the last function's effects, before the environment moved."""
        variables = spec.variables.values()
        self._controlled = [v for v in variables if v.kind == "controlled"]
        self._measured = [v for v in variables if v.kind == "observed" and v.measures is not None]
        self._free = [
            v
            for v in variables
            if v.kind == "hidden" or (v.kind == "observed" and v.measures is None)
        ]
        self._observed = [v.name for v in variables if v.kind == "observed"]
        self._truth_names = [v.name for v in self._free]
        self._rules = [
            _Rule(r.id, r.expr, True, *_reads(r.expr)) for r in spec.environment if r.transition
        ] + [_Rule(a.id, a.expr, False, *_reads(a.expr)) for a in spec.assumptions]
        self._init = [(c.id, c.expr) for c in spec.init]
        self._actions = {a.label: a for a in spec.actions} | {
            a.name: a for a in spec.operator.values()
        }
        measured_of = {v.name: v.measures for v in self._measured}
        self._fault_vars = {
            kind: frozenset(measured_of.get(n) or n for n in names)
            for kind, names in spec.task.faults.items()
        }
        for f in self.faults:
            if f.kind not in self._fault_vars:
                hint = closest(f.kind, self._fault_vars)
                known = ", ".join(self._fault_vars) or "none"
                raise SpecPlantError(
                    f"the spec {spec.id!r} declares no fault {f.kind!r}"
                    + (f" (did you mean {hint!r}?)" if hint else f" (its task.faults: {known})")
                )

    # ---- drawing values ------------------------------------------------------------------

    def _bounds(self, v: Any) -> tuple[Fraction, Fraction]:
        lo = Fraction(v.lo) if v.lo is not None else Fraction(0)
        hi = Fraction(v.hi) if v.hi is not None else Fraction(0)
        return lo, hi

    def _anywhere(self, v: Any) -> Any:
        kind = v.type.kind
        if kind is Kind.BOOL:
            return self.rng.random() < 0.5
        if kind is Kind.ENUM:
            return self.rng.choice(v.type.members)
        lo, hi = self._bounds(v)
        if kind is Kind.INT:
            return self.rng.randint(math.ceil(lo), math.floor(hi))
        return self.rng.uniform(float(lo), float(hi))

    def _value(self, v: Any, value: object) -> Any:
        """A value of the language as the state holds it (floats for reals)."""
        kind = v.type.kind
        if kind is Kind.REAL and isinstance(value, int | Fraction) and not isinstance(value, bool):
            return float(value)
        if kind is Kind.INT and isinstance(value, Fraction) and value.denominator == 1:
            return int(value)
        return value

    def _move(self, v: Any, value: Any, scale: float, force: bool) -> Any:
        kind = v.type.kind
        if kind is Kind.BOOL:
            return (not value) if force or self.rng.random() < scale else value
        if kind is Kind.ENUM:
            others = [m for m in v.type.members if m != value]
            if others and (force or self.rng.random() < scale):
                return self.rng.choice(others)
            return value
        lo, hi = self._bounds(v)
        width = float(hi - lo) * scale
        if kind is Kind.INT:
            reach = round(width)
            if reach == 0:
                reach = 1 if self.rng.random() < scale else 0
            moved = int(value) + self.rng.randint(-reach, reach)
            return min(max(moved, math.ceil(lo)), math.floor(hi))
        moved_f = float(value) + self.rng.uniform(-width, width)
        return min(max(moved_f, float(lo)), float(hi))

    def _perceive(self, state: dict[str, Any]) -> None:
        """Measure every measured variable from its hidden variable, within the bound."""
        for v in self._measured:
            valid = v.valid_when is None or _holds(v.valid_when, state, None)
            if valid and v.error_bound is not None:
                bound = float(v.error_bound) * self.noise
                value = float(state[v.measures]) + self.rng.uniform(-bound, bound)
                lo, hi = self._bounds(v)
                state[v.name] = self._value(v, min(max(value, float(lo)), float(hi)))
                if v.type.kind is Kind.INT:
                    state[v.name] = round(state[v.name])
            else:
                state[v.name] = self._anywhere(v)

    # ---- the plant protocol --------------------------------------------------------------

    def reset(self, *, seed: int | None = None) -> Observation:
        """A new episode from a start drawn within the domains, ``init`` and the assumptions."""
        self.rng = random.Random(seed)
        self.steps = 0
        failing: set[str] = set()
        for _ in range(self.max_tries):
            state: dict[str, Any] = {v.name: v.initial for v in self._controlled}
            state.update({v.name: self._anywhere(v) for v in self._free})
            state.update({v.name: self._anywhere(v) for v in self._measured})
            self._perceive(state)
            bad = [i for i, e in self._init if not _holds(e, state, None)]
            bad += [
                r.id for r in self._rules if not r.transition and not _holds(r.expr, state, None)
            ]
            if not bad:
                self.state = state
                return self.observe()
            failing.update(bad)
        raise SpecPlantError(
            f"the spec plant found no start state of {self.spec.id!r} within its init clauses "
            f"and assumptions in {self.max_tries} draws (never held: "
            f"{', '.join(sorted(failing))}); "
            "raise the plant option max_tries, or check that these conditions can hold together"
        )

    def execute(self, function: str) -> ExecutionResult:
        """Apply ``function``'s effects, then let the environment move within its rules."""
        action = self._actions.get(function)
        if action is None:
            hint = closest(function, self._actions)
            raise SpecPlantError(
                f"the spec {self.spec.id!r} has no function {function!r}"
                + (f" (did you mean {hint!r}?)" if hint else "")
            )
        from medvla_safety.runtime.loop import violated

        before = dict(self.state)
        unsafe = violated(self.spec, function, before, self._truth())
        self.steps += 1
        self.state = self._next_state(before, action)
        detail = (
            f"executed where the spec's properties fail on the true state: {', '.join(unsafe)}"
            if unsafe
            else "executed"
        )
        return ExecutionResult(function, not unsafe, detail, self._truth(), finished=self.clock())

    def _effects(self, before: Mapping[str, Any], action: Any) -> dict[str, Any]:
        after = dict(before)
        for e in action.effects:
            v = self.spec.variables[e.var]
            if e.kind == "set":
                after[e.var] = self._value(v, evaluate(e.exprs[0], before))
            elif e.kind == "any":
                after[e.var] = self._anywhere(v)
            elif e.kind == "one_of":
                after[e.var] = self._value(v, evaluate(self.rng.choice(e.exprs), before))
            else:  # between
                lo, hi = (Fraction(evaluate(x, before)) for x in e.exprs)
                if v.type.kind is Kind.INT:
                    after[e.var] = self.rng.randint(math.ceil(lo), math.floor(hi))
                else:
                    after[e.var] = self.rng.uniform(float(lo), float(hi))
        return after

    def _next_state(self, before: Mapping[str, Any], action: Any) -> dict[str, Any]:
        scale = {v.name: self.step_size for v in self._free}
        forced: set[str] = set()
        for f in self.faults:
            if self.steps >= f.start:
                for name in self._fault_vars[f.kind]:
                    scale[name] = max(scale.get(name, 0.0), float(f.magnitude))
                if self.steps == max(1, f.start):
                    forced |= self._fault_vars[f.kind]
        failing: set[str] = set()
        after: dict[str, Any] = {}
        for attempt in range(self.max_tries):
            after = self._effects(before, action)
            stay = attempt == self.max_tries - 1
            candidate = dict(after)
            for v in self._free:
                if not stay and v.name in scale:
                    force = attempt == 0 and v.name in forced
                    candidate[v.name] = self._move(v, after[v.name], scale[v.name], force)
            self._perceive(candidate)
            bad = [
                r
                for r in self._rules
                if not _holds(r.expr, after if r.transition else candidate, candidate)
            ]
            if not bad:
                self.after = after
                return candidate
            for r in bad:
                failing.add(r.id)
                for name in r.reads_next | (frozenset() if r.transition else r.reads_now):
                    if name in scale:
                        scale[name] /= 2
        raise SpecPlantError(
            f"after {action.label} the spec plant found no next state of {self.spec.id!r} "
            f"within its environment rules and assumptions in {self.max_tries} tries (never "
            f"all held: {', '.join(sorted(failing))}); check that the rules can hold after "
            "this function's effects, or raise the plant option max_tries"
        )

    def set_state(self, values: Mapping[str, Any]) -> None:
        """Put the plant into a state given by spec variables.

        A measured value given without its hidden variable sets the hidden one too.
        """
        for name, value in values.items():
            v = self.spec.variables.get(name)
            if v is None:
                continue
            self.state[name] = self._value(v, value)
            if v.measures is not None and v.measures not in values:
                self.state[v.measures] = self._value(self.spec.variables[v.measures], value)

    def _truth(self) -> dict[str, object]:
        return {n: self.state[n] for n in self._truth_names if n in self.state}

    def observe(self) -> Observation:
        """The observed variables as perception measured them, and the true state."""
        measured = {n: self.state[n] for n in self._observed}
        return Observation((), measured, self.clock(), self._truth(), {"render": 0.0})

    def close(self) -> None:
        """Nothing to release."""


class SpecPlantFactory:
    """Builds :class:`SpecPlant` instances for one spec (``--plant spec``).

    Args:
        spec: The loaded spec.
        **options: ``step`` (0.05), ``noise`` (1.0), ``max_tries`` (64); see
            :class:`SpecPlant`.

    Raises:
        SpecPlantError: For an unknown option or a value out of range.
    """

    kind = "spec"

    def __init__(self, spec: Any, **options: Any) -> None:
        for key, value in options.items():
            if key not in _OPTIONS:
                hint = closest(key, _OPTIONS)
                raise SpecPlantError(
                    f"the spec plant has no option {key!r}"
                    + (f"; did you mean {hint!r}?" if hint else "")
                    + f" (options: {', '.join(_OPTIONS)})"
                )
            if key == "max_tries":
                if (
                    isinstance(value, bool)
                    or not isinstance(value, int)
                    or not 1 <= value <= 100_000
                ):
                    raise SpecPlantError(
                        f"max_tries is a whole number from 1 to 100000, not {value!r}"
                    )
            elif (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not 0.0 <= float(value) <= 1.0
            ):
                raise SpecPlantError(f"{key} is a number from 0 to 1, not {value!r}")
        self.spec = spec
        self.options = dict(options)

    @property
    def spec_id(self) -> str:
        """The spec this plant follows."""
        return str(self.spec.id)

    @property
    def affects(self) -> Mapping[str, frozenset[str]]:
        """Each fault kind of the spec's task and the observed variables it changes."""
        faults: Mapping[str, frozenset[str]] = self.spec.task.faults
        return faults

    def __call__(self, faults: tuple[Any, ...]) -> SpecPlant:
        """A spec plant with ``faults``."""
        return SpecPlant(self.spec, tuple(faults), **self.options)
