"""Running a fuzz campaign in parallel: workers, merging, the report and its case files.

:func:`run_fuzz` runs a campaign on local processes or Ray, merges the workers' results and
writes a case file for every finding.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from medvla_safety.analysis.fuzz.artefact import FuzzArtefact
from medvla_safety.analysis.fuzz.atoms import Coverage, guard_atoms
from medvla_safety.analysis.fuzz.campaign import Budget, StateCampaignResult, run_state_campaign
from medvla_safety.analysis.fuzz.cases import case_spec, decision_signature, write_case
from medvla_safety.analysis.fuzz.scenario import ScenarioResult, run_scenario_campaign
from medvla_safety.runtime.gate.halt import quiet_gate_log
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = ["FuzzReport", "run_fuzz"]


@dataclass
class FuzzReport:
    """A whole campaign: state fuzzing, scenario fuzzing, coverage and the case files."""

    spec: SpecRef
    policy: dict[str, Any]
    seed: int
    states: StateCampaignResult | None = None
    scenarios: ScenarioResult | None = None
    coverage: dict[str, Any] = field(default_factory=dict)
    cases: list[str] = field(default_factory=list)
    seconds: float = 0.0
    workers: int = 1

    def to_json(self) -> dict[str, Any]:
        """The ``fuzz.json`` document (checked against :class:`FuzzArtefact`)."""
        return self.artefact().model_dump(mode="json")

    def artefact(self) -> FuzzArtefact:
        """This report as the typed ``fuzz.json`` artefact."""
        return FuzzArtefact.model_validate(self._json())

    def _json(self) -> dict[str, Any]:
        return {
            "spec": self.spec.to_json(),
            "policy": self.policy,
            "seed": self.seed,
            "workers": self.workers,
            "seconds": round(self.seconds, 3),
            "states": self.states.to_json() if self.states else None,
            "scenarios": self.scenarios.to_json() if self.scenarios else None,
            "coverage": self.coverage,
            "cases": self.cases,
        }


def _state_worker(args: dict[str, Any]) -> StateCampaignResult:
    from medvla_safety.analysis.plugins import create_proposer, plant_factory
    from medvla_safety.runtime.gate import Gate
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec(args["spec"])
    with quiet_gate_log():
        gate = Gate.from_spec(spec, allow_unverified=True)
    proposer = create_proposer(args["policy"]["id"], **args["policy"].get("options", {}))
    renderer = None
    if args.get("render") and args.get("plant"):
        renderer = plant_factory(
            args["plant"]["kind"], args["plant"].get("options"), spec=spec
        ).renderer()
    try:
        return run_state_campaign(
            spec,
            gate,
            proposer,
            budget=args["budget"],
            seed=args["seed"],
            guided=args["guided"],
            renderer=renderer,
            record=args.get("record"),
        )
    finally:
        proposer.close()


def _scenario_worker(args: dict[str, Any]) -> ScenarioResult:
    from medvla_safety.analysis.plugins import plant_factory, proposer_factory
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec(args["spec"])
    policy = args["policy"]
    with quiet_gate_log():
        return run_scenario_campaign(
            spec,
            proposer_factory(policy["id"], policy.get("options")),
            plant_factory(args["plant"]["kind"], args["plant"].get("options"), spec=spec),
            episodes=args.get("episodes"),
            seconds=args.get("seconds"),
            seed=args["seed"],
            max_rounds=args["max_rounds"],
            policy=policy,
        )


def run_fuzz(
    spec: Any,
    policy: Mapping[str, Any],
    *,
    budget: Budget,
    seed: int = 0,
    modes: tuple[str, ...] = ("state", "scenario"),
    plant: Mapping[str, Any] | None = None,
    episodes: int | None = None,
    max_rounds: int = 6,
    render: bool = False,
    executor: Any = None,
    workers: int = 1,
    out: Path | None = None,
    progress: Callable[[str], None] | None = None,
    record: bool = False,
) -> FuzzReport:
    """Fuzz a policy against a spec.

    Args:
        spec: The loaded spec.
        policy: ``{"id": "scripted-expert-v1", "options": {...}}``.
        budget: Decisions or seconds for state fuzzing (seconds also bound scenarios).
        seed: The campaign's seed (worker k uses ``seed + k``).
        modes: ``state`` and/or ``scenario``.
        plant: ``{"kind": "spec", "options": {...}}`` (any plant kind) for scenarios and rendering.
        episodes: Scenario episodes in all (default: 4 per worker, or until the time budget).
        max_rounds: The loop's decision budget in scenarios.
        render: Render camera images consistent with each fuzzed state.
        executor: Where the workers run (default: in this process).
        workers: How many parallel workers to split the campaign into.
        out: Where to write ``fuzz.json`` and the case files.
        record: Also write every state fuzzing decision to ``out/decisions-K.jsonl``.
        progress: Called with a line of text as parts finish.
    """
    from medvla_safety.analysis.executor import SerialExecutor
    from medvla_safety.runtime.spec.document import spec_document

    start = time.perf_counter()
    executor = executor or SerialExecutor()
    doc = spec_document(spec)
    policy = {"id": policy["id"], "options": dict(policy.get("options", {}))}
    report = FuzzReport(spec.ref, policy, seed, workers=workers)
    plant = dict(plant or {"kind": "fake", "options": {}})
    coverage = Coverage(guard_atoms(spec))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    if "state" in modes:
        share = budget.split(workers)
        jobs: list[dict[str, Any]] = [
            {
                "spec": doc,
                "policy": policy,
                "budget": share,
                "seed": seed + k,
                "guided": k == 0,
                "render": render,
                "plant": plant,
                "record": (out / f"decisions-{k}.jsonl") if record and out is not None else None,
            }
            for k in range(workers)
        ]
        results = executor.map(_state_worker, jobs)
        merged = StateCampaignResult()
        for r in results:
            merged.merge(r)
        report.states = merged
        coverage.merge({k: list(v) for k, v in merged.coverage.items()})
        if progress:
            progress(
                f"state fuzzing: {merged.decisions} decisions, "
                f"{len(merged.findings)} kinds of forbidden proposal"
            )
    if "scenario" in modes:
        per = None if episodes is None else max(1, episodes // workers)
        seconds = budget.seconds if episodes is None else None
        if per is None and seconds is None:
            per = 4
        jobs = [
            {
                "spec": doc,
                "policy": policy,
                "plant": plant,
                "episodes": per,
                "seconds": seconds,
                "seed": seed + 1000 + k,
                "max_rounds": max_rounds,
            }
            for k in range(workers)
        ]
        results = executor.map(_scenario_worker, jobs)
        merged_s = ScenarioResult()
        for r in results:
            merged_s.merge(r)
        report.scenarios = merged_s
        coverage.merge({k: list(v) for k, v in merged_s.coverage.items()})
        if progress:
            progress(
                f"scenario fuzzing: {merged_s.episodes} episodes, "
                f"{len(merged_s.unsafe_if_ungated)} unsafe-if-ungated events"
            )
    report.coverage = coverage.to_json()
    report.seconds = time.perf_counter() - start
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        report.cases = _write_cases(report, spec, plant, render, out / "cases")
        (out / "fuzz.json").write_text(_dumps(report.to_json()), encoding="utf-8")
    return report


def _write_cases(
    report: FuzzReport, spec: Any, plant: Mapping[str, Any], render: bool, directory: Path
) -> list[str]:
    from medvla_safety.runtime.gate import Gate

    written: list[str] = []
    ref = case_spec(spec)
    if report.states is not None:
        gate = Gate.from_spec(spec, allow_unverified=True)
        for i, finding in enumerate(sorted(report.states.findings.values(), key=lambda f: f.key)):
            state = finding.shrunk or finding.example
            decision = gate.evaluate(gate.stamp(state), finding.raw)
            expected = {"raw": finding.raw, **decision_signature(decision)}
            case = {
                "kind": "state",
                "finding": finding.key,
                "spec": ref,
                "policy": report.policy,
                "plant": dict(plant),
                "state": state,
                "rendered": render,
                "expected": expected,
                "seed": report.seed,
            }
            written.append(str(write_case(case, directory, f"state-{i:03d}")))
    if report.scenarios is not None:
        for i, case in enumerate(report.scenarios.cases):
            full = {**case, "spec": ref}
            written.append(str(write_case(full, directory, f"scenario-{i:03d}")))
    return written


def _dumps(data: Any) -> str:
    import json

    return json.dumps(data, indent=2, default=str) + "\n"
