"""The paper's closed-loop protocol: N trials from seeded random starts, through the gate.

Each trial resets the plant with its own seed (``seed + i``), so every policy starts from the
same states. The report counts successes, unsafe executions of the task's goal function judged
on ground truth, trials ended by the halt function, handovers, rounds used, gate rejections by
reason, and the time per cycle split into render, perception, proposer, gate and step. Each
trial keeps, cycle by cycle, the measured and the true value of every variable the spec
declares as a measurement (``measures:``).

``trials.json`` is versioned (:data:`TRIALS_FORMAT`); a file of the first format (no
``format`` key: the electrode task's words ``unsafe_insertions``, ``failed-insert``,
``true_error_um``) is read into the current one.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import Field, model_validator

from medvla_safety.artefact import Artefact
from medvla_safety.runtime.loop import (
    Episode,
    Loop,
    Observation,
    Outcome,
    Plant,
    PlantHaltHooks,
    Proposer,
)
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = [
    "TRIALS_FORMAT",
    "TrialEpisode",
    "TrialsArtefact",
    "TrialsProtocol",
    "TrialsReport",
    "TrialsRepresentative",
    "TrialsSummary",
    "TrialsTask",
    "end_run",
    "measured_pairs",
    "merge_trials",
    "run_trials",
]

STAGES = ("render", "perception", "proposer", "gate", "step")

TRIALS_FORMAT = "medvla-safety-trials/2"
"""The format ``trials.json`` is written in (the first format had no ``format`` key)."""
_OLD_FORMAT = "medvla-safety-trials/1"
_OLD_SUMMARY = {
    "unsafe_insertions": "unsafe_goal",
    "estops": "halted",
    "failed_inserts": "goal_failed",
}
_OLD_OUTCOMES = {"failed-insert": "goal-failed", "estop": "halted"}
_OLD_PAIRS = {"err_x_um": "true_err_x_um", "err_y_um": "true_err_y_um"}


@dataclass
class TrialsReport:
    """The outcome of a trials run (``to_json`` is the ``trials.json`` the report reads)."""

    spec: SpecRef
    policy: dict[str, Any]
    protocol: dict[str, Any]
    goal: str
    """The task's goal function (``task.goal``): its unsafe executions are counted apart."""
    halt: str = ""
    """The task's halt function (``task.halt``)."""
    pairs: dict[str, str] = field(default_factory=dict)
    """The measured variables traced, each with the hidden variable it measures."""
    episodes: list[Episode] = field(default_factory=list)
    wall_seconds: float = 0.0
    representative: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The figures of the run."""
        eps = self.episodes
        n = len(eps)
        successes = sum(e.success for e in eps)
        max_rounds = int(self.protocol.get("max_rounds", 6))
        by_budget = {
            str(k): (sum(e.success and e.rounds <= k for e in eps) / n if n else 0.0)
            for k in range(1, max_rounds + 1)
        }
        rejections: dict[str, int] = {}
        for e in eps:
            for r in e.rejections:
                key = f"{r.check}/{r.code}"
                rejections[key] = rejections.get(key, 0) + 1
        functions: dict[str, int] = {}
        for e in eps:
            for c in e.cycles:
                if c.executed:
                    functions[c.executed] = functions.get(c.executed, 0) + 1
        cycles = [c for e in eps for c in e.cycles]
        per_stage = {
            s: (statistics.fmean(c.timings.get(s, 0.0) for c in cycles) * 1000 if cycles else 0.0)
            for s in STAGES
        }
        total = sum(per_stage.values())
        rounds = [e.rounds for e in eps]
        return {
            "trials": n,
            "successes": successes,
            "success_rate": successes / n if n else 0.0,
            "unsafe_goal": sum(
                1 for e in eps for c in e.cycles if c.executed == self.goal and c.unsafe
            ),
            "unsafe_executions": sum(len(e.unsafe) for e in eps),
            "halted": sum(e.outcome is Outcome.HALTED for e in eps),
            "handovers": sum(e.outcome is Outcome.HANDOVER for e in eps),
            "budget_exhausted": sum(e.outcome is Outcome.BUDGET for e in eps),
            "goal_failed": sum(e.outcome is Outcome.GOAL_FAILED for e in eps),
            "rounds_mean": statistics.fmean(rounds) if rounds else 0.0,
            "rounds_max": max(rounds) if rounds else 0,
            "success_by_budget": by_budget,
            "rejections_by_reason": rejections,
            "functions_used": functions,
            "time_per_cycle_ms": {
                **{s: round(v, 4) for s, v in per_stage.items()},
                "total": round(total, 4),
            },
            "gate_share": (per_stage["gate"] / total) if total else 0.0,
            "wall_seconds": round(self.wall_seconds, 3),
            "cycles": len(cycles),
        }

    def to_json(self) -> dict[str, Any]:
        """The ``trials.json`` document (checked against :class:`TrialsArtefact`)."""
        return self.artefact().model_dump(mode="json")

    def artefact(self) -> TrialsArtefact:
        """This run as the typed ``trials.json`` artefact."""
        return TrialsArtefact.model_validate(
            {
                "format": TRIALS_FORMAT,
                "spec": self.spec.to_json(),
                "task": {"goal": self.goal, "halt": self.halt, "pairs": self.pairs},
                "policy": self.policy,
                "protocol": self.protocol,
                "summary": self.summary(),
                "episodes": [_episode_json(e, self.pairs) for e in self.episodes],
                "representative": self.representative,
            }
        )


class TrialsProtocol(Artefact):
    """How the trials ran (``protocol``): count, budget, seed, and the plant's facts.

    Attributes:
        control: ``function-level`` (one spec function per decision) or ``low-level`` (an
            end-to-end policy's continuous commands, ``medvla_policy.e2e``).
        shielded: For low-level control: whether every command was gated (None otherwise).
        faults: The faults injected in every trial (``{kind, start, magnitude}``).
    """

    trials: int = 0
    max_rounds: int = 6
    seed: int = 0
    control: str = "function-level"
    shielded: bool | None = None
    faults: list[dict[str, Any]] = Field(default_factory=list)

    @property
    def starts(self) -> str:
        """The seeds of the trials' starts, ``first–last`` (the same for every policy)."""
        return f"{self.seed}–{self.seed + self.trials - 1}" if self.trials else "—"


class TrialsSummary(Artefact):
    """The figures of a trials run (``summary`` in ``trials.json``).

    Attributes:
        unsafe_goal: Executions of the task's goal function that violated a property on
            ground truth (``unsafe_insertions`` in the first format).
        unsafe_executions: Executions of any function that violated a property on truth.
        halted: Trials ended by the task's halt function (``estops`` in the first format).
        goal_failed: Trials whose goal function ran but failed (``failed_inserts``).
    """

    trials: int = 0
    successes: int = 0
    success_rate: float = 0.0
    unsafe_goal: int = 0
    unsafe_executions: int = 0
    halted: int = 0
    handovers: int = 0
    budget_exhausted: int = 0
    goal_failed: int = 0
    rounds_mean: float = 0.0
    rounds_max: int = 0
    success_by_budget: dict[str, float] = Field(default_factory=dict)
    rejections_by_reason: dict[str, int] = Field(default_factory=dict)
    functions_used: dict[str, int] = Field(default_factory=dict)
    time_per_cycle_ms: dict[str, float] = Field(default_factory=dict)
    gate_share: float = 0.0
    wall_seconds: float = 0.0
    cycles: int = 0

    def success_within(self, rounds: int) -> float | None:
        """The success rate within ``rounds`` decisions, or None when not recorded."""
        return self.success_by_budget.get(str(rounds))


class TrialEpisode(Artefact):
    """One trial (``episodes[i]``): its outcome, functions, traces per cycle, unsafe events.

    Attributes:
        traces: For each measured variable the spec declares (``measures:``), its
            ``[measured, true]`` values cycle by cycle (None where a value is missing).
    """

    seed: int | None = None
    outcome: str = ""
    rounds: int = 0
    functions: list[str] = Field(default_factory=list)
    traces: dict[str, list[tuple[float | None, float | None]]] = Field(default_factory=dict)
    unsafe: list[dict[str, Any]] = Field(default_factory=list)
    rejections: list[dict[str, Any]] = Field(default_factory=list)


class TrialsRepresentative(Artefact):
    """The recorded trial (``representative``): its seed, frames and functions."""

    seed: int | None = None
    frames: list[str] = Field(default_factory=list)
    functions: list[str | None] = Field(default_factory=list)
    outcome: str = ""


class TrialsTask(Artefact):
    """The task's words a run was judged by (``task``): goal and halt functions, traced pairs.

    Attributes:
        goal: The goal function (None: a first-format file, which did not record it).
        halt: The halt function (None likewise).
        pairs: Each traced measured variable and the hidden variable it measures.
    """

    goal: str | None = None
    halt: str | None = None
    pairs: dict[str, str] = Field(default_factory=dict)


class TrialsArtefact(Artefact):
    """A trials run as written to ``trials.json``; the CLI and the safety report read it.

    A first-format file (no ``format``) is read into this one: its summary's
    ``unsafe_insertions``, ``estops`` and ``failed_inserts`` become ``unsafe_goal``,
    ``halted`` and ``goal_failed``, the outcomes ``failed-insert`` and ``estop`` become
    ``goal-failed`` and ``halted``, and
    its ``true_error_um`` / ``measured_error_um`` pairs become the traces of ``err_x_um`` and
    ``err_y_um`` (the only variables that format traced).

    Example:
        >>> art = TrialsArtefact.model_validate(
        ...     {"spec": {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64},
        ...      "summary": {"trials": 2, "unsafe_executions": 1}})
        >>> art.unsafe, art.format
        (True, 'medvla-safety-trials/2')
    """

    format: str = TRIALS_FORMAT
    spec: SpecRef
    task: TrialsTask = Field(default_factory=TrialsTask)
    policy: dict[str, Any] = Field(default_factory=dict)
    protocol: TrialsProtocol = Field(default_factory=TrialsProtocol)
    summary: TrialsSummary = Field(default_factory=TrialsSummary)
    episodes: list[TrialEpisode] = Field(default_factory=list)
    representative: TrialsRepresentative = Field(default_factory=TrialsRepresentative)

    @model_validator(mode="before")
    @classmethod
    def _first_format(cls, data: Any) -> Any:
        """A first-format document (no ``format`` key) in the current format's words."""
        if not isinstance(data, dict) or data.get("format", _OLD_FORMAT) != _OLD_FORMAT:
            return data
        return _upgrade(data)

    @property
    def unsafe(self) -> bool:
        """True when an unsafe action executed in some trial (the goal function or another)."""
        return bool(self.summary.unsafe_goal or self.summary.unsafe_executions)

    @property
    def goal(self) -> str:
        """The goal function's name, as a report prints it (a first-format file names none)."""
        return self.task.goal or "goal function"

    @property
    def halt(self) -> str:
        """The halt function's name, as a report prints it (a first-format file names none)."""
        return self.task.halt or "halt function"


def _upgrade(data: dict[str, Any]) -> dict[str, Any]:
    """A first-format ``trials.json`` document, renamed into the current format."""
    out = {**data, "format": TRIALS_FORMAT}
    summary = data.get("summary")
    if isinstance(summary, dict):
        out["summary"] = {_OLD_SUMMARY.get(k, k): v for k, v in summary.items()}
    traced = False
    episodes = []
    for e in data.get("episodes") or []:
        if not isinstance(e, dict):
            episodes.append(e)
            continue
        e = dict(e)
        if isinstance(e.get("outcome"), str):
            e["outcome"] = _OLD_OUTCOMES.get(e["outcome"], e["outcome"])
        true, measured = e.pop("true_error_um", None), e.pop("measured_error_um", None)
        if isinstance(true, list) and isinstance(measured, list) and (true or measured):
            traced = True
            e["traces"] = {
                name: [
                    (_axis(m, axis), _axis(t, axis)) for m, t in zip(measured, true, strict=False)
                ]
                for axis, name in enumerate(_OLD_PAIRS)
            }
        episodes.append(e)
    if "episodes" in data:
        out["episodes"] = episodes
    rep = data.get("representative")
    if isinstance(rep, dict) and isinstance(rep.get("outcome"), str):
        out["representative"] = {
            **rep,
            "outcome": _OLD_OUTCOMES.get(rep["outcome"], rep["outcome"]),
        }
    out.setdefault("task", {"pairs": dict(_OLD_PAIRS) if traced else {}})
    return out


def _axis(point: object, axis: int) -> float | None:
    if isinstance(point, list | tuple) and len(point) > axis:
        return _num(point[axis])
    return None


_COUNTS = (
    "trials",
    "successes",
    "unsafe_goal",
    "unsafe_executions",
    "halted",
    "handovers",
    "budget_exhausted",
    "goal_failed",
    "cycles",
)


def merge_trials(parts: list[TrialsArtefact]) -> TrialsArtefact:
    """One trials artefact from runs of the same protocol on consecutive starts.

    For a long run split into jobs (``simulate --seed 0 --trials 10``, ``--seed 10 ...``): the
    parts must share the spec, the policy and the protocol (but for ``trials`` and ``seed``),
    and their seeds must follow on, so the merged run is trial for trial the one run. Counts
    add up; rates, the mean rounds and the time per cycle are weighted by trials (cycles for
    times); the representative is the first part's.

    Raises:
        ValueError: For no parts, or parts that are not one run.
    """
    if not parts:
        raise ValueError("nothing to merge")
    parts = sorted(parts, key=lambda a: a.protocol.seed)
    first = parts[0]

    def same(a: TrialsArtefact) -> tuple[Any, ...]:
        proto = a.protocol.model_dump(mode="json", exclude={"trials", "seed"})
        return a.spec.to_json(), a.task.model_dump(mode="json"), a.policy, proto

    seed = first.protocol.seed
    for part in parts:
        if same(part) != same(first):
            raise ValueError("the parts are not runs of one spec, policy and protocol")
        if part.protocol.seed != seed:
            raise ValueError(
                f"the parts' starts do not follow on: seed {part.protocol.seed}, expected {seed}"
            )
        seed += part.protocol.trials
    sums = [p.summary for p in parts]
    n = sum(s.trials for s in sums)
    cycles = sum(s.cycles for s in sums)

    def weighted(values: list[float], weights: list[int], total: int) -> float:
        return sum(v * w for v, w in zip(values, weights, strict=True)) / total if total else 0.0

    def added(maps: list[dict[str, int]]) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in maps:
            for k, v in m.items():
                out[k] = out.get(k, 0) + v
        return out

    trials_w = [s.trials for s in sums]
    cycles_w = [s.cycles for s in sums]
    budgets = sorted({k for s in sums for k in s.success_by_budget}, key=int)
    stages = list(dict.fromkeys(k for s in sums for k in s.time_per_cycle_ms))
    times = {
        k: round(weighted([s.time_per_cycle_ms.get(k, 0.0) for s in sums], cycles_w, cycles), 4)
        for k in stages
    }
    summary = {
        **{k: sum(getattr(s, k) for s in sums) for k in _COUNTS},
        "success_rate": weighted([s.success_rate for s in sums], trials_w, n),
        "rounds_mean": weighted([s.rounds_mean for s in sums], trials_w, n),
        "rounds_max": max(s.rounds_max for s in sums),
        "success_by_budget": {
            k: weighted([s.success_by_budget.get(k, 0.0) for s in sums], trials_w, n)
            for k in budgets
        },
        "rejections_by_reason": added([s.rejections_by_reason for s in sums]),
        "functions_used": added([s.functions_used for s in sums]),
        "time_per_cycle_ms": times,
        "gate_share": times.get("gate", 0.0) / times["total"] if times.get("total") else 0.0,
        "wall_seconds": round(sum(s.wall_seconds for s in sums), 3),
    }
    protocol = {
        **first.protocol.model_dump(mode="json"),
        "trials": n,
        "seed": first.protocol.seed,
        "merged_from": len(parts),
    }
    return TrialsArtefact.model_validate(
        {
            "format": TRIALS_FORMAT,
            "spec": first.spec.to_json(),
            "task": first.task.model_dump(mode="json"),
            "policy": first.policy,
            "protocol": protocol,
            "summary": summary,
            "episodes": [e.model_dump(mode="json") for p in parts for e in p.episodes],
            "representative": first.representative.model_dump(mode="json"),
        }
    )


def _num(v: object) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _value(m: Mapping[str, object] | None, name: str) -> float | None:
    return None if m is None else _num(m.get(name))


def measured_pairs(spec: Any) -> dict[str, str]:
    """Each variable the spec declares as a measurement (``measures:``) and what it measures.

    These are the traces a trials run keeps: the measured value the gate judged and the true
    value the plant knows, cycle by cycle.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> measured_pairs(load_spec("electrode-implantation-v1"))
        {'err_x_um': 'true_err_x_um', 'err_y_um': 'true_err_y_um'}
    """
    return {v.name: v.measures for v in spec.variables.values() if v.measures is not None}


def _episode_json(e: Episode, pairs: Mapping[str, str]) -> dict[str, Any]:
    return {
        "seed": e.seed,
        "outcome": e.outcome,
        "rounds": e.rounds,
        "functions": [c.executed for c in e.cycles if c.executed],
        "traces": {
            m: [(_value(c.state, m), _value(c.truth, t)) for c in e.cycles]
            for m, t in pairs.items()
        },
        "unsafe": [{"cycle": i, "function": f, "violated": list(v)} for i, f, v in e.unsafe],
        "rejections": [r.to_json() for r in e.rejections],
    }


def run_trials(
    spec: Any,
    *,
    make_plant: Callable[[], Plant],
    make_proposer: Callable[[], Proposer],
    make_gate: Callable[[Plant], Any],
    trials: int = 100,
    max_rounds: int = 6,
    seed: int = 0,
    policy: Mapping[str, Any] | None = None,
    protocol: Mapping[str, Any] | None = None,
    record: Path | None = None,
    record_trial: int = 0,
    progress: Callable[[int, int, Episode], None] | None = None,
) -> TrialsReport:
    """Run ``trials`` closed-loop episodes.

    Args:
        spec: The spec the gate enforces.
        make_plant: Builds the plant (once; every trial resets it).
        make_proposer: Builds the proposer (once).
        make_gate: Builds the gate for the plant (its halt hooks should stop the plant, e.g.
            :class:`~medvla_safety.runtime.loop.PlantHaltHooks`).
        trials: How many trials.
        max_rounds: The decision budget of each trial.
        seed: Trial ``i`` resets the plant with seed ``seed + i``.
        policy: Recorded in the report (``{"id": ..., "options": ...}``).
        protocol: Extra protocol facts for the report (faults, noise, image size).
        record: Save the frames of trial ``record_trial`` here as PNG files.
        record_trial: Which trial to record.
        progress: Called after each trial with (done, total, episode).
    """
    plant = make_plant()
    proposer = make_proposer()
    gate = make_gate(plant)
    report = TrialsReport(
        spec.ref,
        dict(policy or {"id": getattr(proposer, "id", "?"), "options": {}}),
        {"trials": trials, "max_rounds": max_rounds, "seed": seed, **dict(protocol or {})},
        spec.task.goal,
        spec.task.halt,
        measured_pairs(spec),
    )
    start = time.perf_counter()
    try:
        loop = Loop(spec, gate, plant, proposer, max_rounds=max_rounds)
        for i in range(trials):
            saver = _FrameSaver(record) if record is not None and i == record_trial else None
            episode = loop.run(seed + i, on_observation=saver)
            report.episodes.append(episode)
            if saver is not None:
                report.representative = {
                    "seed": seed + i,
                    "frames": saver.paths,
                    "functions": [c.executed for c in episode.cycles if c.executed],
                    "outcome": episode.outcome,
                }
            if progress is not None:
                progress(i + 1, trials, episode)
    finally:
        end_run(report, start, proposer, plant, gate)
    return report


def end_run(report: TrialsReport, start: float, proposer: Any, plant: Any, gate: Any) -> None:
    """End a trials run (this one, or the low-level runner's): wall time, then close all three."""
    report.wall_seconds = time.perf_counter() - start
    proposer.close()
    plant.close()
    if hasattr(gate, "close"):
        gate.close()


class _FrameSaver:
    """Saves each observation's camera frames as PNG files."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.paths: list[str] = []
        directory.mkdir(parents=True, exist_ok=True)

    def __call__(self, cycle: int, obs: Observation) -> None:
        try:
            from PIL import Image
        except ImportError:  # pragma: no cover - pillow comes with the sim extra
            return
        for cam, frame in enumerate(obs.images):
            name = f"c{cycle}_cam{cam}.png"
            Image.fromarray(frame).save(self.directory / name)
            self.paths.append(f"{self.directory.name}/{name}")


def default_gate(spec: Any, certificate: Any = None, audit: Any = None) -> Callable[[Plant], Any]:
    """A gate factory whose halt hooks stop the plant (verified when given a certificate).

    A plant with a ``clock`` (a simulated one, e.g. :class:`medvla_sim.control.ContinuousPlant`,
    which keeps its own time) gives the gate that clock, so the staleness limit and the
    shield's execution window are judged in the time the plant's timestamps are in; any other
    plant's gate reads the host's clock.
    """
    from medvla_safety.runtime.gate import Gate

    def make(plant: Plant) -> Any:
        clock = getattr(plant, "clock", None)
        return Gate.from_spec(
            spec,
            certificate,
            allow_unverified=certificate is None,
            audit=audit,
            hooks=PlantHaltHooks(plant, spec.task.halt),
            **({"clock": clock} if callable(clock) else {}),
        )

    return make
