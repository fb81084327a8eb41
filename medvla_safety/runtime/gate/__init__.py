"""The runtime gate: strict parsing of proposals, state validation, compiled guards."""

from medvla_safety.runtime.gate.decision import WORLD_MOVED, Check, Decision, HaltStep, Reason
from medvla_safety.runtime.gate.explain import GuardExplainer
from medvla_safety.runtime.gate.gate import Gate
from medvla_safety.runtime.gate.halt import HaltHooks, LoggingHaltHooks, quiet_gate_log, run_halt
from medvla_safety.runtime.gate.proposal import (
    ParseFailure,
    Proposal,
    format_triplet,
    parse_proposal,
)
from medvla_safety.runtime.gate.state import TIMESTAMP, StateProblem, StateValidator

__all__ = [
    "TIMESTAMP",
    "WORLD_MOVED",
    "Check",
    "Decision",
    "Gate",
    "GuardExplainer",
    "HaltHooks",
    "HaltStep",
    "LoggingHaltHooks",
    "ParseFailure",
    "Proposal",
    "Reason",
    "StateProblem",
    "StateValidator",
    "format_triplet",
    "parse_proposal",
    "quiet_gate_log",
    "run_halt",
]
