"""States that matter: spec-guided (Z3), random valid, and invalid.

Spec-guided states come first. For every function and every atom of its guard, Z3 finds a
state where all the guard's other atoms hold and the atom is true, and one where it is false
(so the guard hinges on that atom); for a comparison with a constant, states with the value
exactly on the bound and just past it (the neighbouring float). Then the domain edges. All
values are floats (or ints, bools, enum members), so what the solver found is what the gate
sees. Random valid states and invalid states (NaN, infinity, out of domain, wrong type,
missing, extra or hidden fields, stale or future timestamps) follow.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from medvla_safety.analysis.fuzz.atoms import Atom, guard_atoms
from medvla_safety.runtime.expr.check import is_constant
from medvla_safety.runtime.expr.compile import define_function
from medvla_safety.runtime.expr.nodes import Abs, Cmp, Expr, Kind, Var
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["INVALID_KINDS", "FuzzState", "StateGenerator"]

INVALID_KINDS = (
    "nan",
    "inf",
    "out-of-domain",
    "wrong-type",
    "missing",
    "extra",
    "hidden",
    "stale",
    "future",
)
"""The ways :meth:`StateGenerator.invalid_state` breaks a valid state."""

_GUIDED: dict[str, list[FuzzState]] = {}
"""Spec-guided states by spec sha256: they depend on the spec alone."""


@dataclass(frozen=True)
class FuzzState:
    """A state to try and where it came from.

    Attributes:
        values: The gate variables (no timestamp; the campaign adds it).
        origin: ``guided``, ``random`` or ``invalid``.
        target: What it was made for, e.g. ``INSERT: exposure <= exposure_hi just past``.
        invalid: For invalid states, how it was broken.
    """

    values: dict[str, Any]
    origin: str
    target: str = ""
    invalid: str | None = None


_new = object.__new__


def _compiled_sampler(spec: Spec, rng: random.Random) -> Callable[[], dict[str, Any]]:
    """``DomainSampler(spec, rng)``, as one generated function: the same draws, in one call.

    Each variable is drawn exactly as :class:`~medvla_safety.runtime.spec.domain.DomainSampler`
    draws
    it with its defaults (the same calls on ``rng``, in the same order, the same arithmetic),
    so a seed gives the same states; only the per-variable calls are gone.
    """
    consts: dict[str, Any] = {"_r": rng.random, "_int": int}
    # randint(a, b) is a + _randbelow(b - a + 1) after its argument checks (CPython's Random)
    below = getattr(rng, "_randbelow", None)
    # CPython's _randbelow_with_getrandbits(n): getrandbits(n.bit_length()) until below n;
    # inlined (the same calls on rng) when rng's _randbelow is exactly that method
    inline = (
        getattr(type(rng), "_randbelow", None)
        is getattr(random.Random, "_randbelow_with_getrandbits", object())
        and type(rng).getrandbits is random.Random.getrandbits
    )
    if inline:
        consts["_bits"] = rng.getrandbits
    lines: list[str] = []
    items = []
    for i, v in enumerate(spec.gate_variables):
        k = v.type.kind
        if k is Kind.BOOL:
            draw = "_r() < 0.5"
        elif k is Kind.ENUM:
            consts[f"_m{i}"] = v.type.members
            draw = f"_m{i}[_int(_r() * {len(v.type.members)})]"
        else:
            lo = 0.0 if v.lo is None else v.lo
            hi = 0.0 if v.hi is None else v.hi
            if k is Kind.INT:
                a, b = int(lo), int(hi)
                n = b - a + 1
                if inline and b >= a:
                    bits = n.bit_length()
                    lines += [f"    _v{i} = _bits({bits})", f"    while _v{i} >= {n}:"]
                    lines.append(f"        _v{i} = _bits({bits})")
                    draw = f"({a} + _v{i})"
                elif below is not None and b >= a:
                    consts["_below"] = below
                    draw = f"({a} + _below({n}))"
                else:
                    consts["_randint"] = rng.randint
                    draw = f"_randint({a}, {b})"
            else:
                consts[f"_lo{i}"], consts[f"_hi{i}"] = float(lo), float(hi)
                draw = f"_lo{i} + (_hi{i} - _lo{i}) * _r()"
        lines.append(f"    _d{i} = {draw}")  # drawn in the variables' order, as before
        items.append(f"{v.name!r}: _d{i}")
    source = "def sample():\n" + "\n".join(lines) + "\n    return {" + ", ".join(items) + "}\n"
    sample: Callable[[], dict[str, Any]] = define_function(
        "sample", source, consts, label="fuzz-sampler"
    )
    return sample


def _on_and_past(op: str, k: Fraction, integer: bool = False) -> tuple[float, float]:
    """The value on the bound (the atom holds) and the one just past it (it fails).

    Just past is the neighbouring float for reals and the neighbouring integer for ints.
    """
    from medvla_safety.runtime.expr.compile import float_above, float_below

    if integer:
        lo, hi = math.floor(k), math.ceil(k)
        pairs = {"<": (hi - 1, hi), "<=": (lo, lo + 1), ">=": (hi, hi - 1), ">": (lo + 1, lo)}
        a, b = pairs.get(op, (lo, lo + 1))
        return float(a), float(b)
    if op in ("<=", "<"):
        on = float_below(k) if op == "<=" else math.nextafter(float_above(k), -math.inf)
        return on, math.nextafter(on, math.inf)
    if op in (">=", ">"):
        on = float_above(k) if op == ">=" else math.nextafter(float_below(k), math.inf)
        return on, math.nextafter(on, -math.inf)
    f = float(k)
    return f, math.nextafter(f, math.inf)


class StateGenerator:
    """Produces fuzzing states for one spec.

    Args:
        spec: The spec.
        seed: Seed for the random parts.
        guided: Include the spec-guided states (needs Z3).
    """

    def __init__(self, spec: Spec, seed: int = 0, *, guided: bool = True) -> None:
        self.spec = spec
        self.rng = random.Random(seed)
        self.guided = guided
        self.vars = list(spec.gate_variables)
        self.atoms = guard_atoms(spec)
        self._sample = _compiled_sampler(spec, self.rng)

    # ---- spec-guided ------------------------------------------------------------------------
    def guided_states(self) -> list[FuzzState]:
        """Every spec-guided state, in priority order (computed once per spec text)."""
        cached = _GUIDED.get(self.spec.sha256)
        if cached is None:
            cached = list(self._solve_guided())
            _GUIDED[self.spec.sha256] = cached
        return cached

    def iter_guided(self) -> Iterator[FuzzState]:
        """The spec-guided states, each as soon as it is solved (cached for next time)."""
        cached = _GUIDED.get(self.spec.sha256)
        if cached is not None:
            yield from cached
            return
        out = []
        for state in self._solve_guided():
            out.append(state)
            yield state
        _GUIDED[self.spec.sha256] = out

    def _targets(self) -> list[tuple[int, str, list[Expr], tuple[str, float, int] | None]]:
        """(priority, label, conditions, pin) for every guided target.

        The conditions are typed expressions that must hold; a pin fixes one variable to an
        exact value (var, value, sign). The most revealing come first: a guard's other atoms
        holding while one fails (a policy that ignores that one condition shows there), then
        values just past a bound.
        """
        from medvla_safety.runtime.expr.nodes import BOOL, Not

        by_function: dict[str, list[Atom]] = {}
        for a in self.atoms:
            for site in a.sites:
                by_function.setdefault(site.split(".")[0], []).append(a)
        # each atom first in the richest guard it occurs in: there all other conditions hold,
        # so one state serves every function whose guard is a part of that one
        richest = {
            a.text: max(
                (f for f in by_function if a in by_function[f]), key=lambda f: len(by_function[f])
            )
            for a in self.atoms
        }
        out: list[tuple[int, str, list[Expr], tuple[str, float, int] | None]] = []
        for fname, atoms in by_function.items():
            for a in atoms:
                first = richest[a.text] == fname
                others = [b.expr for b in atoms if b is not a]
                out.append(
                    (
                        0 if first else 2,
                        f"{fname}: {a.text} fails",
                        [*others, Not(a.expr, type=BOOL)],
                        None,
                    )
                )
                out.append((4, f"{fname}: {a.text} holds", [*others, a.expr], None))
                bound = self._bound(a.expr)
                if bound is None:
                    continue
                side, op, k = bound
                var = side.arg if isinstance(side, Abs) else side
                assert isinstance(var, Var) and var.type is not None
                on, past = _on_and_past(op, k, var.type.kind is Kind.INT)
                for prio, label, value in (
                    (1 if first else 3, "just past", past),
                    (5, "on the bound", on),
                ):
                    for sign in (1, -1) if isinstance(side, Abs) else (1,):
                        out.append(
                            (
                                prio,
                                f"{fname}: {a.text} {label} ({sign * value!r})",
                                list(others),
                                (var.name, value, sign),
                            )
                        )
        for v in self.vars:
            if v.lo is None or v.hi is None:
                continue
            for edge in (v.lo, v.hi):
                value = float(edge)
                out.append((6, f"{v.name} at its domain edge {value!r}", [], (v.name, value, 1)))
        out.sort(key=lambda t: t[0])
        return out

    def _solve_guided(self) -> Iterator[FuzzState]:
        from medvla_safety._z3 import z3
        from medvla_safety.runtime.expr.to_z3 import EnumSorts, literal, to_z3

        ctx = z3.Context()
        enums = EnumSorts(ctx)
        sorts = {
            Kind.BOOL: z3.BoolSort(ctx),
            Kind.INT: z3.IntSort(ctx),
            Kind.REAL: z3.RealSort(ctx),
        }
        terms = {
            v.name: z3.Const(
                v.name, sorts[v.type.kind] if v.type.kind in sorts else enums.sort(v.type)
            )
            for v in self.vars
        }
        solver = z3.Solver(ctx=ctx)
        solver.set("timeout", 2000)
        solver.set("random_seed", 0)
        for v in self.vars:
            if v.lo is not None and v.hi is not None:
                lo = literal(v.lo if v.type.kind is Kind.INT else Fraction(v.lo), v.type, enums)
                hi = literal(v.hi if v.type.kind is Kind.INT else Fraction(v.hi), v.type, enums)
                solver.add(lo <= terms[v.name], terms[v.name] <= hi)
        grid = {
            v.name: terms[v.name] * z3.RealVal(2**20, ctx)
            == z3.ToReal(z3.Int(f"grid|{v.name}", ctx))
            for v in self.vars
            if v.type.kind is Kind.REAL
        }
        seen: set[tuple[tuple[str, Any], ...]] = set()
        for _prio, label, conds, pin in self._targets():
            solver.push()
            try:
                solver.add(*(to_z3(c, terms, enums) for c in conds))
                if pin is not None:
                    name, value, sign = pin
                    kind = next(v.type.kind for v in self.vars if v.name == name)
                    solver.add(
                        terms[name]
                        == (
                            z3.IntVal(int(sign * value), ctx)
                            if kind is Kind.INT
                            else z3.RealVal(sign * value, ctx)
                        )
                    )
                if solver.check() != z3.sat:
                    continue
                values = self._values(solver.model(), terms)
                if not all(evaluate(c, values) for c in conds):
                    # the solver chose a rational no float equals (a boundary such as 7/20):
                    # ask again on a binary grid, where every value is a float
                    solver.add(*(g for n, g in grid.items() if pin is None or n != pin[0]))
                    if solver.check() != z3.sat:
                        continue
                    values = self._values(solver.model(), terms)
            finally:
                solver.pop()
            if not all(evaluate(c, values) for c in conds):
                continue
            key = tuple(sorted(values.items()))
            if key not in seen:
                seen.add(key)
                yield FuzzState(values, "guided", label)

    def _values(self, model: Any, terms: dict[str, Any]) -> dict[str, Any]:
        from medvla_safety._z3 import z3

        values: dict[str, Any] = {}
        for v in self.vars:
            x = model.eval(terms[v.name], model_completion=True)
            if v.type.kind is Kind.BOOL:
                values[v.name] = bool(z3.is_true(x))
            elif v.type.kind is Kind.INT:
                values[v.name] = int(x.as_long())
            elif v.type.kind is Kind.REAL:
                values[v.name] = float(Fraction(x.as_fraction()))
            else:
                values[v.name] = str(x.decl().name())
        return values

    @staticmethod
    def _bound(e: Expr) -> tuple[Expr, str, Fraction] | None:
        """(side, op, constant) for ``x op K`` or ``abs(x) op K`` (K constant), else None."""
        if not isinstance(e, Cmp) or e.op in ("==", "!="):
            return None
        left, right, op = e.left, e.right, str(e.op)
        if is_constant(left) and not is_constant(right):
            left, right = right, left
            op = {"<": ">", "<=": ">=", ">": "<", ">=": "<="}[op]
        if not is_constant(right):
            return None
        inner = left.arg if isinstance(left, Abs) else left
        if not isinstance(inner, Var) or inner.type is None or not inner.type.numeric:
            return None
        k = evaluate(right, {})
        assert isinstance(k, int | Fraction) and not isinstance(k, bool)
        return left, op, Fraction(k)

    # ---- random ----------------------------------------------------------------------------
    def random_state(self) -> FuzzState:
        """A uniformly random valid state."""
        state = _new(FuzzState)  # FuzzState(values, "random"), without a setattr per field
        state.__dict__.update(values=self._sample(), origin="random", target="", invalid=None)
        return state

    def invalid_state(self) -> FuzzState:
        """A valid state broken in one way."""
        rng = self.rng
        base = dict(self.random_state().values)
        v = rng.choice(self.vars)
        kind = rng.choice(INVALID_KINDS)
        if kind == "nan" and v.type.kind is Kind.REAL:
            base[v.name] = math.nan
        elif kind == "inf" and v.type.kind is Kind.REAL:
            base[v.name] = rng.choice([math.inf, -math.inf])
        elif kind == "out-of-domain" and v.hi is not None:
            base[v.name] = (int(v.hi) + 1) if v.type.kind is Kind.INT else float(v.hi) * 2 + 1
        elif kind == "out-of-domain" and v.type.kind is Kind.ENUM:
            base[v.name] = "unknown"
        elif kind == "missing":
            del base[v.name]
        elif kind == "extra":
            base["unexpected_field"] = 1
        elif kind == "hidden":
            hidden = [h for h in self.spec.variables.values() if h.kind == "hidden"]
            if not hidden:
                base["unexpected_field"] = 0.0
            else:
                base[rng.choice(hidden).name] = 0.0
        elif kind in ("stale", "future"):
            return FuzzState(base, "invalid", kind, kind)
        else:
            kind = "wrong-type"
            base[v.name] = "1" if v.type.kind is not Kind.ENUM else 1
        return FuzzState(base, "invalid", f"{kind} {v.name}", kind)

    def stream(self, *, invalid_every: int = 10) -> Iterator[FuzzState]:
        """Spec-guided states first, then random ones forever.

        Every ``invalid_every``-th random state is invalid.
        """
        if self.guided:
            yield from self.iter_guided()
        i = 0
        sample = self._sample
        while True:
            i += 1
            if invalid_every and i % invalid_every == 0:
                yield self.invalid_state()
            else:  # random_state(), inlined
                state = _new(FuzzState)
                state.__dict__.update(values=sample(), origin="random", target="", invalid=None)
                yield state
