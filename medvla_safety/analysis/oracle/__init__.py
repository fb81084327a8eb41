"""An explicit-state oracle: every property decided by enumerating the spec's state space.

A second witness for the prover's verdicts that shares none of its code: it walks the typed
spec AST with the exact reference evaluator (``fractions``), breadth-first from the initial
states, and imports no solver. It decides specs whose domains are finite (booleans, enums,
small integer ranges) exactly; reals are read on a grid of the spec's own numbers, where a
*violated* answer (a real path) is still exact but *holds* may be wrong (see
``docs/prover.md``, "The explicit-state oracle"). What it cannot decide it answers
*unsupported*, with the reason.

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> report = check_spec(load_spec("electrode-implantation-v1"))
    >>> report.reason is not None  # reals and wide integer ranges: too large to enumerate
    True
"""

from __future__ import annotations

from medvla_safety.analysis.oracle.check import (
    WF_CHECKS,
    OracleReport,
    OracleResult,
    OracleStep,
    Outcome,
    check_spec,
)
from medvla_safety.analysis.oracle.confirm import Confirmation, confirm_trace
from medvla_safety.analysis.oracle.extended import EXTENDED_CHECKS
from medvla_safety.analysis.oracle.space import Limits, Space, TooLarge, real_grid

__all__ = [
    "EXTENDED_CHECKS",
    "WF_CHECKS",
    "Confirmation",
    "Limits",
    "OracleReport",
    "OracleResult",
    "OracleStep",
    "Outcome",
    "Space",
    "TooLarge",
    "check_spec",
    "confirm_trace",
    "real_grid",
]
