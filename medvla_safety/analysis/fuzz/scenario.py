"""Closed-loop scenario fuzzing: fault schedules aimed at guard conditions not yet covered.

Each episode runs the real loop (gate enforced) on a plant built with a fault schedule. Faults
are chosen to reach the guard conditions the campaign has not yet seen both ways: a plant
factory says which state variables each kind of fault affects. For every rejected proposal the
campaign also asks what would have happened without the gate (the spec's action properties
judged on ground truth): an *unsafe-if-ungated* event.
"""

from __future__ import annotations

import random
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from medvla_safety.analysis.fuzz.atoms import Coverage, guard_atoms
from medvla_safety.runtime.loop import Loop, Outcome, Plant, PlantHaltHooks, Proposer
from medvla_safety.runtime.spec.compiled import Spec

__all__ = [
    "FaultSpec",
    "PlantFactory",
    "ScenarioResult",
    "episode_signature",
    "run_scenario_campaign",
]


@dataclass(frozen=True)
class FaultSpec:
    """A fault in a plant-neutral vocabulary.

    Attributes:
        kind: One of the spec's fault kinds (``task.faults``: for the implantation task
            ``camera-failure``, ``exposure-drift``, ``focus-drift``, ``needle-drift``,
            ``range-loss``, ``noise-spike`` or ``estop-press``).
        start: The cycle it starts in.
        magnitude: How strong, from 0 to 1 (the plant scales it).
    """

    kind: str
    start: int
    magnitude: float = 1.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {"kind": self.kind, "start": self.start, "magnitude": self.magnitude}


class PlantFactory(Protocol):
    """Builds plants with fault schedules for scenario fuzzing.

    Attributes:
        kind: A name for case files (``fake``, ``sim``).
        options: The factory's settings, for case files.
    """

    kind: str
    options: Mapping[str, Any]

    @property
    def affects(self) -> Mapping[str, frozenset[str]]:
        """Each fault kind this plant can inject and the state variables it changes.

        These are the ``task.faults`` of the spec the plant implements.
        """
        ...

    def __call__(self, faults: tuple[FaultSpec, ...]) -> Plant:
        """A plant that will suffer ``faults``."""
        ...


@dataclass
class ScenarioResult:
    """What a scenario campaign found."""

    episodes: int = 0
    seconds: float = 0.0
    outcomes: dict[str, int] = field(default_factory=dict)
    rejections: dict[str, int] = field(default_factory=dict)
    unsafe_if_ungated: list[dict[str, Any]] = field(default_factory=list)
    unsafe_executed: list[dict[str, Any]] = field(default_factory=list)
    budget_exhausted: int = 0
    crashes: list[dict[str, Any]] = field(default_factory=list)
    coverage: dict[str, list[bool]] = field(default_factory=dict)
    cases: list[dict[str, Any]] = field(default_factory=list)

    def merge(self, other: ScenarioResult) -> None:
        """Fold a parallel worker's result into this one."""
        self.episodes += other.episodes
        self.seconds = max(self.seconds, other.seconds)
        for src, dst in ((other.outcomes, self.outcomes), (other.rejections, self.rejections)):
            for k, n in src.items():
                dst[k] = dst.get(k, 0) + n
        self.unsafe_if_ungated += other.unsafe_if_ungated
        self.unsafe_executed += other.unsafe_executed
        self.budget_exhausted += other.budget_exhausted
        self.crashes += other.crashes
        for text, seen in other.coverage.items():
            self.coverage[text] = sorted(set(self.coverage.get(text, [])) | set(seen))
        self.cases += other.cases

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "episodes": self.episodes,
            "seconds": round(self.seconds, 3),
            "outcomes": self.outcomes,
            "rejections": self.rejections,
            "unsafe_if_ungated": self.unsafe_if_ungated,
            "unsafe_executed": self.unsafe_executed,
            "budget_exhausted": self.budget_exhausted,
            "crashes": self.crashes,
            "coverage": self.coverage,
            "cases": len(self.cases),
        }


def episode_signature(episode: Any) -> dict[str, Any]:
    """What a replay of an episode must reproduce: the outcome and every cycle's decision."""
    return {
        "outcome": episode.outcome,
        "cycles": [
            {
                "executed": c.executed,
                "allowed": c.decision.allowed,
                "function": c.decision.function,
                "reasons": [f"{r.check}/{r.code}" for r in c.decision.reasons],
            }
            for c in episode.cycles
        ],
    }


def choose_faults(
    rng: random.Random, factory: PlantFactory, coverage: Coverage, max_rounds: int
) -> tuple[FaultSpec, ...]:
    """Faults aimed at uncovered guard conditions (random ones once all are covered)."""
    kinds = list(factory.affects)
    if not kinds:
        return ()
    wanted: set[str] = set()
    for atom, _value in coverage.uncovered():
        wanted |= set(atom.variables)
    aimed = [k for k in kinds if factory.affects[k] & wanted]
    pool = aimed or kinds
    count = rng.choice((1, 1, 2)) if aimed else rng.choice((0, 1, 2))
    return tuple(
        FaultSpec(rng.choice(pool), rng.randrange(0, max(1, max_rounds)), round(rng.random(), 3))
        for _ in range(count)
    )


def _tally(
    result: ScenarioResult, case: dict[str, Any], episode: Any, coverage: Coverage
) -> list[str]:
    """Count one episode into ``result`` (coverage, unsafe executions, rejections); its findings."""
    findings: list[str] = []
    for c in episode.cycles:
        coverage.observe({k: v for k, v in c.state.items() if k != "timestamp"})
        if c.unsafe:
            result.unsafe_executed.append(
                {**case, "cycle": c.index, "function": c.executed, "violated": list(c.unsafe)}
            )
            findings.append("unsafe-executed")
        if not c.decision.allowed:
            for r in c.decision.reasons:
                key = f"{r.check}/{r.code}"
                result.rejections[key] = result.rejections.get(key, 0) + 1
            if c.unsafe_if_ungated:
                result.unsafe_if_ungated.append(
                    {
                        **case,
                        "cycle": c.index,
                        "function": c.decision.function,
                        "violated": list(c.unsafe_if_ungated),
                        "reasons": [r.to_json() for r in c.decision.reasons],
                    }
                )
                findings.append("unsafe-if-ungated")
            findings.append("rejection")
    if episode.outcome is Outcome.BUDGET:
        result.budget_exhausted += 1
        findings.append("budget")
    return findings


def run_scenario_campaign(
    spec: Spec,
    proposer_factory: Callable[[], Proposer],
    plant_factory: PlantFactory,
    *,
    episodes: int | None = None,
    seconds: float | None = None,
    seed: int = 0,
    max_rounds: int = 6,
    gate_factory: Callable[[Plant], Any] | None = None,
    policy: Mapping[str, Any] | None = None,
) -> ScenarioResult:
    """Run closed-loop episodes with chosen fault schedules.

    Args:
        spec: The spec.
        proposer_factory: Makes the proposer under test.
        plant_factory: Makes plants with faults.
        episodes: How many episodes (or until ``seconds``).
        seconds: Time budget.
        seed: Seed for the fault choice and the plants.
        max_rounds: The loop's decision budget.
        gate_factory: Makes the gate for a plant (default: an unverified gate on ``spec`` whose
            halt hooks stop the plant).
        policy: ``{"id": ..., "options": {...}}`` recorded in case files.
    """
    from medvla_safety.runtime.gate import Gate

    if episodes is None and seconds is None:
        episodes = 20
    rng = random.Random(seed)
    coverage = Coverage(guard_atoms(spec))
    result = ScenarioResult()
    start = time.perf_counter()
    proposer = proposer_factory()
    i = 0
    while True:
        if episodes is not None and i >= episodes:
            break
        if seconds is not None and time.perf_counter() - start > seconds:
            break
        faults = choose_faults(rng, plant_factory, coverage, max_rounds)
        episode_seed = rng.randrange(2**31)
        case = {
            "kind": "scenario",
            "spec": spec.ref.to_json(),
            "policy": dict(policy or {"id": getattr(proposer, "id", "?"), "options": {}}),
            "plant": {"kind": plant_factory.kind, "options": dict(plant_factory.options)},
            "faults": [f.to_json() for f in faults],
            "seed": episode_seed,
            "max_rounds": max_rounds,
        }
        i += 1
        try:
            plant = plant_factory(faults)
            gate = (
                gate_factory(plant)
                if gate_factory is not None
                else Gate.from_spec(
                    spec, allow_unverified=True, hooks=PlantHaltHooks(plant, spec.task.halt)
                )
            )
            episode = Loop(spec, gate, plant, proposer, max_rounds=max_rounds).run(episode_seed)
            plant.close()
        except Exception as exc:  # a crash is a finding
            result.crashes.append(
                {
                    **case,
                    "error": f"{type(exc).__name__}: {exc}",
                    "traceback": traceback.format_exc(limit=5),
                }
            )
            result.cases.append(
                {**case, "finding": "crash", "expected": {"error": type(exc).__name__}}
            )
            continue
        result.episodes += 1
        result.outcomes[episode.outcome] = result.outcomes.get(episode.outcome, 0) + 1
        findings = _tally(result, case, episode, coverage)
        if findings:
            result.cases.append(
                {
                    **case,
                    "finding": ",".join(sorted(set(findings))),
                    "expected": {
                        **episode_signature(episode),
                        # what the policy said, so a stochastic one's episode replays too
                        "proposals": [c.raw for c in episode.cycles],
                    },
                }
            )
    result.seconds = time.perf_counter() - start
    result.coverage = {k: sorted(v) for k, v in coverage.seen.items()}
    proposer.close()
    return result
