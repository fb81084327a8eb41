"""The runtime gate: strict parsing of proposals, state validation, compiled guards."""

from medvla_safety.gate.gate import Decision, Gate, HaltHooks, HaltStep, LoggingHaltHooks, Reason
from medvla_safety.gate.proposal import ParseFailure, Proposal, format_triplet, parse_proposal
from medvla_safety.gate.state import TIMESTAMP, StateProblem, StateValidator

__all__ = [
    "TIMESTAMP",
    "Decision",
    "Gate",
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
]
