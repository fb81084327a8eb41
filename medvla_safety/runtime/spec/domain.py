"""One sampler of states within the spec's domains (fuzzing, conformance kits, corpora).

Each gate variable gets a draw compiled once: a bool is ``random() < p_true``, an enum member
``members[int(random() * len(members))]``, an int ``randint(lo, hi)`` and a real
``lo + (hi - lo) * random()`` (the same as ``uniform(lo, hi)``). Bounds a variable lacks read
as ``default``. The draws are made in the order of ``spec.gate_variables``, so a seed gives the
same states wherever it is used.

Two options shape reals for text corpora (both off by default, and then draw nothing extra):
``small`` first draws ``random() < p_small`` and, if so, narrows the range to
``[-small, small]`` (where that meets the domain), so most values are small as in the
task; ``digits`` rounds to that many decimals (kept inside the bounds).

Example:
    >>> import random
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> sample = DomainSampler(spec, random.Random(0))
    >>> set(sample()) == {v.name for v in spec.gate_variables}
    True
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

from medvla_safety.runtime.expr.nodes import Kind
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["DomainSampler"]


class DomainSampler:
    """Draws gate states within the spec's domains.

    Args:
        spec: The spec.
        rng: The random source (shared with the caller, so its draws interleave with them).
        p_true: The probability of ``True`` for a bool.
        default: The (lo, hi) of a number whose bound the spec leaves open.
        small: If given, a real is drawn from ``[-small, small]`` (within its domain)
            with probability ``p_small``, else from its whole domain.
        p_small: The probability of the small range (with ``small``).
        digits: If given, reals are rounded to this many decimals.
    """

    def __init__(
        self,
        spec: Spec,
        rng: random.Random,
        *,
        p_true: float = 0.5,
        default: tuple[float, float] = (0.0, 0.0),
        small: float | None = None,
        p_small: float = 0.8,
        digits: int | None = None,
    ) -> None:
        self.rng = rng
        self.variables = list(spec.gate_variables)
        self._small = small
        self._p_small = p_small
        self._digits = digits
        self._draws = [(v.name, self._draw(v, p_true, default)) for v in self.variables]

    def _draw(self, v: Any, p_true: float, default: tuple[float, float]) -> Callable[[], Any]:
        rng = self.rng
        k = v.type.kind
        if k is Kind.BOOL:
            return lambda: rng.random() < p_true
        if k is Kind.ENUM:
            members = v.type.members
            return lambda: members[int(rng.random() * len(members))]
        lo = default[0] if v.lo is None else v.lo
        hi = default[1] if v.hi is None else v.hi
        if k is Kind.INT:
            lo_i, hi_i = int(lo), int(hi)
            return lambda: rng.randint(lo_i, hi_i)
        lo_f, hi_f = float(lo), float(hi)
        if self._small is None and self._digits is None:
            return lambda: lo_f + (hi_f - lo_f) * rng.random()
        return self._shaped_real(lo_f, hi_f)

    def _shaped_real(self, lo: float, hi: float) -> Callable[[], float]:
        rng, p_small, digits = self.rng, self._p_small, self._digits
        near = (lo, hi)
        if self._small is not None:
            near = (max(lo, -self._small), min(hi, self._small))
            if near[0] > near[1]:  # the domain lies beyond the small range
                near = (lo, hi)

        def draw() -> float:
            a, b = near if self._small is not None and rng.random() < p_small else (lo, hi)
            x = a + (b - a) * rng.random()
            return x if digits is None else min(max(round(x, digits), lo), hi)

        return draw

    def __call__(self) -> dict[str, Any]:
        """One state: a value for every gate variable."""
        return {name: draw() for name, draw in self._draws}
