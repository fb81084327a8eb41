"""One sampler of states within the spec's domains (fuzzing, conformance kits, corpora).

Each gate variable gets a draw compiled once: a bool is ``random() < p_true``, an enum member
``members[int(random() * len(members))]``, an int ``randint(lo, hi)`` and a real
``lo + (hi - lo) * random()`` (the same as ``uniform(lo, hi)``). Bounds a variable lacks read
as ``default``. The draws are made in the order of ``spec.gate_variables``, so a seed gives the
same states wherever it is used.

Example:
    >>> import random
    >>> from medvla_safety.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> sample = DomainSampler(spec, random.Random(0))
    >>> set(sample()) == {v.name for v in spec.gate_variables}
    True
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

from medvla_safety.expr.nodes import Kind
from medvla_safety.spec.compiled import Spec

__all__ = ["DomainSampler"]


class DomainSampler:
    """Draws gate states within the spec's domains.

    Args:
        spec: The spec.
        rng: The random source (shared with the caller, so its draws interleave with them).
        p_true: The probability of ``True`` for a bool.
        default: The (lo, hi) of a number whose bound the spec leaves open.
    """

    def __init__(
        self,
        spec: Spec,
        rng: random.Random,
        *,
        p_true: float = 0.5,
        default: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.rng = rng
        self.variables = list(spec.gate_variables)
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
        return lambda: lo_f + (hi_f - lo_f) * rng.random()

    def __call__(self) -> dict[str, Any]:
        """One state: a value for every gate variable."""
        return {name: draw() for name, draw in self._draws}
