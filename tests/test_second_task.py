"""A second task runs through prove, gate, loop and fuzz with no kernel edit.

The spec (``tests/specs/drug_injection.yaml``) shares no function or variable name with the
implantation task: its halt function is ``HALT_PUMP``, its goal ``INJECT``. Every kernel
path that used to name ``E_STOP``, ``INSERT`` or the implantation instruction reads them
from ``spec.task`` instead, and this file keeps it so.
"""

from __future__ import annotations

import random
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.analysis.fuzz import Budget, FaultSpec, run_scenario_campaign, run_state_campaign
from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.testing import ScriptProposer
from medvla_safety.runtime.gate.proposal import format_triplet as triplet
from medvla_safety.runtime.loop import (
    ExecutionResult,
    Loop,
    Observation,
    PlantHaltHooks,
    ProposerInput,
    ProposerReply,
)
from medvla_safety.runtime.spec import Spec, load_spec

SPEC_PATH = Path(__file__).parent / "specs" / "drug_injection.yaml"


@pytest.fixture(scope="module")
def injection() -> Spec:
    return load_spec(SPEC_PATH)


class PumpPlant:
    """A syringe pump: the site may be lost, the line pressure may spike, a stop latches."""

    def __init__(self, faults: tuple[FaultSpec, ...] = ()) -> None:
        self.faults = faults
        self.t = 0
        self.site = False
        self.pressure = 6.0
        self.latched = False
        self.rng = random.Random(0)

    def reset(self, *, seed: int | None = None) -> Observation:
        self.rng = random.Random(seed)
        self.t, self.site, self.latched = 0, False, False
        self.pressure = self.rng.uniform(0.0, 8.0)
        return self.observe()

    def execute(self, function: str) -> ExecutionResult:
        self.t += 1
        if self.latched and function != "HALT_PUMP":
            return ExecutionResult(function, False, "latched")
        if function == "CONFIRM_SITE":
            self.site = True
        elif function == "VENT_LINE":
            self.pressure = self.rng.uniform(0.0, 3.0)
        elif function == "HALT_PUMP":
            self.latched = True
        ok = function != "INJECT" or (self.site and self.pressure <= 4.0)
        return ExecutionResult(function, ok)

    def observe(self) -> Observation:
        for f in self.faults:
            if f.start == self.t:
                if f.kind == "site-lost":
                    self.site = False
                elif f.kind == "pressure-spike":
                    self.pressure = 5.0 + 5.0 * f.magnitude
                elif f.kind == "stop-press":
                    self.latched = True
        measured = {
            "site_confirmed": self.site,
            "line_pressure": self.pressure,
            "stop_latched": self.latched,
        }
        return Observation((), measured, time.time(), truth=dict(measured))

    def close(self) -> None:
        pass


class PumpFactory:
    kind = "pump"
    options: Mapping[str, Any] = {}

    def __init__(self, spec: Spec) -> None:
        self.affects = spec.task.faults

    def __call__(self, faults: tuple[FaultSpec, ...]) -> PumpPlant:
        return PumpPlant(faults)


def careful(o: ProposerInput) -> str:
    s = o.state
    if not s["site_confirmed"]:
        name = "CONFIRM_SITE"
    elif float(s["line_pressure"]) > 4.0:  # type: ignore[arg-type]
        name = "VENT_LINE"
    else:
        name = "INJECT"
    return triplet(name)


def test_the_task_is_read_from_the_spec(injection: Spec) -> None:
    task = injection.task
    assert (task.halt, task.goal) == ("HALT_PUMP", "INJECT")
    assert task.instruction == "Inject one dose at the confirmed site."
    assert set(task.faults) == {"site-lost", "pressure-spike", "stop-press"}
    assert "E_STOP" not in injection.function_names


def test_it_proves(injection: Spec) -> None:
    report = prove(injection)
    assert {r.id for r in report.results} >= {p.id for p in injection.properties}
    assert all(r.verdict is Verdict.PROVED for r in report.results), report.results
    assert report.exit_code == 0


def test_the_gate_halts_with_the_tasks_halt_function(injection: Spec) -> None:
    gate = Gate.from_spec(injection, allow_unverified=True)
    state = {**injection.example_state(), "timestamp": gate.clock()}
    state.update(site_confirmed=False, line_pressure=1.0)
    rejected = gate.check(state, triplet("INJECT"))
    assert not rejected.allowed and rejected.reasons[0].check == "guard"
    # the halt protocol executed HALT_PUMP: the state measured before it is judged no more
    assert gate.allowed(state) == frozenset()
    state = {**state, "timestamp": gate.clock()}  # measured again, after the halt
    assert gate.allowed(state) == {"HALT_PUMP"}  # latched: only the halt function
    again = gate.check(state, triplet("CONFIRM_SITE"))
    assert [r.code for r in again.reasons] == ["awaiting-reset"]
    assert "only HALT_PUMP is allowed" in again.reasons[0].message
    assert gate.check(state, triplet("HALT_PUMP")).allowed


def run_loop(injection: Spec, outputs: list[Any], seed: int) -> Any:
    plant = PumpPlant()
    hooks = PlantHaltHooks(plant, injection.task.halt)
    gate = Gate.from_spec(injection, allow_unverified=True, hooks=hooks)
    episode = Loop(injection, gate, plant, ScriptProposer(outputs)).run(seed=seed)
    return episode, hooks, plant


def test_the_loop_reaches_the_goal_and_halts_on_the_halt_function(injection: Spec) -> None:
    episode, _, _ = run_loop(injection, [careful], seed=3)
    assert episode.outcome == "success"
    assert episode.cycles[-1].executed == "INJECT"
    halted, _, plant = run_loop(injection, [triplet("HALT_PUMP")], seed=3)
    assert halted.outcome == "halted" and plant.latched
    # A rejection runs the halt protocol with the task's halt function on the plant.
    handed, hooks, plant = run_loop(injection, [triplet("INJECT")], seed=3)
    assert handed.outcome == "handover"
    assert hooks.events[0] == "e_stop" and plant.latched


def test_the_loop_poses_the_tasks_instruction(injection: Spec) -> None:
    seen: list[str] = []

    def record(o: ProposerInput) -> str:
        seen.append(o.instruction)
        return careful(o)

    run_loop(injection, [record], seed=0)
    assert seen and set(seen) == {injection.task.instruction}


def test_state_fuzzing_runs(injection: Spec) -> None:
    gate = Gate.from_spec(injection, allow_unverified=True)
    blind = ScriptProposer([triplet("INJECT")])
    result = run_state_campaign(injection, gate, blind, budget=Budget(decisions=200), seed=1)
    assert result.decisions == 200
    assert result.by_function["INJECT"][1] > 0  # the gate rejected some blind injections
    assert any(k.startswith("INJECT | INJECT.") for k in result.findings)
    assert not result.invalid_accepted


def test_scenario_fuzzing_aims_the_tasks_faults(injection: Spec) -> None:
    def proposer() -> Any:
        return ScriptProposer([careful])

    result = run_scenario_campaign(
        injection, proposer, PumpFactory(injection), episodes=12, seed=2, max_rounds=5
    )
    assert result.episodes == 12 and not result.crashes
    kinds = {f["kind"] for case in result.cases for f in case["faults"]}
    assert kinds <= set(injection.task.faults)
    assert not result.unsafe_executed


def test_a_reply_is_parsed_against_the_tasks_functions(injection: Spec) -> None:
    pin = ProposerInput(
        0, (), injection.task.instruction, {}, frozenset(), injection.function_names, injection.id
    )
    assert ProposerReply.from_raw(triplet("HALT_PUMP"), pin).function == "HALT_PUMP"
    assert ProposerReply.from_raw(triplet("E_STOP"), pin).function is None
