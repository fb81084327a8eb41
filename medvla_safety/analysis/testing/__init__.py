"""Test kits for people who extend medvla-safety: fakes, conformance checks, synthetic specs.

- :func:`check_proposer` — run it on your proposer before registering it.
- :class:`FakePlant`, :class:`ScriptProposer` — a kinematic plant and a replaying proposer.
- :class:`FakeClock`, :class:`DelayedProposer` — simulated time, and a model that thinks long.
- :func:`synthetic_spec` — specs of any size, for scaling tests.
- :func:`medvla_safety.analysis.testing.specs.specs` — Hypothesis strategies for random small specs
  of
  every feature, and :func:`medvla_safety.analysis.testing.differential.compare`, which checks that
  the prover, the cvc5 re-check and the explicit-state oracle agree on one (both import
  Hypothesis or the solvers, so import them by module).
- :class:`~medvla_safety.runtime.audit.MemoryAuditSink` — an in-memory audit sink.
"""

from __future__ import annotations

from typing import Any

from medvla_safety.analysis.testing.fakes import (
    DelayedProposer,
    FakeClock,
    FakePlant,
    FakePlantConfig,
    FakePlantFactory,
    ScriptProposer,
)
from medvla_safety.analysis.testing.synthetic import synthetic_spec
from medvla_safety.runtime.audit.log import MemoryAuditSink

__all__ = [
    "DelayedProposer",
    "FakeClock",
    "FakePlant",
    "FakePlantConfig",
    "FakePlantFactory",
    "MemoryAuditSink",
    "ScriptProposer",
    "check_proposer",
    "synthetic_spec",
]


def __getattr__(name: str) -> Any:
    if name == "check_proposer":
        from medvla_safety.analysis.testing.proposers import check_proposer

        return check_proposer
    raise AttributeError(f"module 'medvla_safety.analysis.testing' has no attribute {name!r}")
