"""Fuzzing policies against the spec: states, closed-loop scenarios, cases and coverage.

:func:`run_fuzz` runs a campaign in parallel (local processes or Ray), merges the workers'
results and writes a case file for every finding.
"""

from medvla_safety.analysis.fuzz.artefact import FuzzArtefact
from medvla_safety.analysis.fuzz.atoms import Atom, Coverage, guard_atoms
from medvla_safety.analysis.fuzz.campaign import (
    Budget,
    Finding,
    StateCampaignResult,
    run_state_campaign,
)
from medvla_safety.analysis.fuzz.cases import (
    CaseFile,
    ReplayResult,
    case_spec,
    decision_signature,
    read_case,
    replay,
    write_case,
)
from medvla_safety.analysis.fuzz.run import FuzzReport, run_fuzz
from medvla_safety.analysis.fuzz.scenario import FaultSpec, ScenarioResult, run_scenario_campaign
from medvla_safety.analysis.fuzz.states import FuzzState, StateGenerator

__all__ = [
    "Atom",
    "Budget",
    "CaseFile",
    "Coverage",
    "FaultSpec",
    "Finding",
    "FuzzArtefact",
    "FuzzReport",
    "FuzzState",
    "ReplayResult",
    "ScenarioResult",
    "StateCampaignResult",
    "StateGenerator",
    "case_spec",
    "decision_signature",
    "guard_atoms",
    "read_case",
    "replay",
    "run_fuzz",
    "run_scenario_campaign",
    "run_state_campaign",
    "write_case",
]
