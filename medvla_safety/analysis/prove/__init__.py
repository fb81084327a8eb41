"""The prover: every property of a spec, PROVED, REFUTED or UNKNOWN, with evidence.

:func:`prove` (in :mod:`~medvla_safety.analysis.prove.run`) runs every check; the records are in
:mod:`~medvla_safety.analysis.prove.results`, certificates in
:mod:`~medvla_safety.analysis.prove.certificate`.
"""

from medvla_safety.analysis.prove.results import (
    ProofReport,
    PropertyResult,
    Trace,
    TraceStep,
    Verdict,
)
from medvla_safety.analysis.prove.run import prove
from medvla_safety.analysis.prove.solver import SolverOptions, make_solver

__all__ = [
    "ProofReport",
    "PropertyResult",
    "SolverOptions",
    "Trace",
    "TraceStep",
    "Verdict",
    "make_solver",
    "prove",
]
