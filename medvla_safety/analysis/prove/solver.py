"""The one place solvers are made: seeded, with a timeout, and named for certificates.

Z3 is imported when a solver is made, not when this module is: certificates and options are
usable (by the runtime gate) without the solver installed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["SolverOptions", "make_solver", "solver_name", "solver_version"]


@dataclass(frozen=True)
class SolverOptions:
    """How every solver of a proof run is configured.

    Attributes:
        seed: Z3's random seed; the same seed and version give the same answers.
        timeout_ms: Limit per solver query; a query that runs out answers UNKNOWN.
        k_max: Largest k tried for k-induction.
        bmc_depth: Deepest unrolling searched for witnesses and counterexamples.
        spacer: When k-induction fails, let Z3's Spacer search for an inductive invariant.
    """

    seed: int = 0
    timeout_ms: int = 10_000
    k_max: int = 3
    bmc_depth: int = 8
    spacer: bool = True

    def __post_init__(self) -> None:
        if self.timeout_ms <= 0:
            raise ValueError("timeout_ms must be positive")
        if not 0 <= self.k_max <= 50:
            raise ValueError("k_max must be between 0 and 50")
        if not 0 <= self.bmc_depth <= 200:
            raise ValueError("bmc_depth must be between 0 and 200")


def solver_name() -> str:
    """The solver in certificates, e.g. ``z3 5.4.1``."""
    return f"z3 {solver_version()}"


def solver_version() -> str:
    """Z3's version string."""
    from medvla_safety._z3 import z3

    return str(z3.get_version_string())


def make_solver(options: SolverOptions, ctx: Any = None) -> Any:
    """A fresh Z3 solver configured from ``options``, in context ``ctx`` (None: global).

    Example:
        >>> s = make_solver(SolverOptions(seed=1, timeout_ms=500))
        >>> s.check()
        sat
    """
    from medvla_safety._z3 import z3

    solver = z3.Solver(ctx=ctx)
    solver.set("random_seed", options.seed)
    solver.set("timeout", options.timeout_ms)
    return solver
