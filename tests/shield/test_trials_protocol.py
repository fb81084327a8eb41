"""The kernel's low-level trials protocol on a plant of its own: no simulator, no policy package.

A scripted plant implements :class:`~medvla_safety.runtime.shield.trials.ContinuousPlant`: the
tip starts in the alignment zone (450 µm), descends by each command's ``dz_um`` and reaches
the goal 100 µm below the shield's plane (0 µm).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import pytest

from medvla_safety.runtime.gate import quiet_gate_log
from medvla_safety.runtime.loop import Observation, Outcome
from medvla_safety.runtime.shield.map import ShieldError, load_shield
from medvla_safety.runtime.shield.trials import LowLevelPolicy, run_low_level_trials
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.trials import default_gate
from tests.conftest import ready_state

SPEC = load_spec("electrode-implantation-v1")
SHIELD = load_shield(SPEC)
MEASURED = {
    k: v
    for k, v in ready_state().items()
    if k in SPEC.variables and SPEC.variables[k].kind == "observed"
}
DOWN = [0.0, 0.0, -60.0, 0.0, 0.0, 0.0, 0.0]


@dataclass
class Step:
    observation: Observation
    tip_z_um: float
    shown: list[str] = field(default_factory=list)

    def for_policy(self, instruction: str) -> Any:
        self.shown.append(instruction)
        return SimpleNamespace(tip_z_um=self.tip_z_um, instruction=instruction)


@dataclass(frozen=True)
class Report:
    moved: bool
    goal_reached: bool
    truth: dict[str, object]
    refused: str = ""
    goal_failed: bool = False
    detail: str = "moved"
    truth_at_goal: dict[str, object] = field(default_factory=dict)


class Plant:
    """Starts at 450 µm, in the alignment zone; the goal is reached 100 µm below the plane."""

    def __init__(self, miss: bool = False) -> None:
        self.limits = SimpleNamespace(steps_per_round=4, rate_hz=10.0)
        self.execution_order = SHIELD.order
        self.z, self.miss, self.closed, self.shown = 450.0, miss, False, []
        self.truth_at_goal = {"true_err_x_um": 1.5, "true_err_y_um": -2.5}

    def _step(self) -> Step:
        truth = {"true_err_x_um": 1.0, "true_err_y_um": -2.0}
        obs = Observation((), dict(MEASURED), time.time(), truth)
        step = Step(obs, self.z)
        step.shown = self.shown
        return step

    def reset(self, *, seed: int | None = None) -> Step:
        self.z = 450.0
        return self._step()

    def observe(self) -> Step:
        return self._step()

    def tip_z_um(self) -> float:
        return self.z

    def step(self, command: Any) -> Report:
        self.z += float(command[2])
        reached = self.z <= -100.0
        truth = {"true_err_x_um": 9.0, "true_err_y_um": -2.5}  # where the tip ended
        return Report(
            True,
            reached and not self.miss,
            truth,
            goal_failed=reached and self.miss,
            truth_at_goal=self.truth_at_goal if self.z < 0 <= self.z - float(command[2]) else {},
        )

    def close(self) -> None:
        self.closed = True


class Down:
    id = "down-v1"

    def reset(self) -> None:
        pass

    def act(self, observation: Any) -> list[float]:
        return DOWN

    def close(self) -> None:
        pass


def run(plant: Plant, policy: Any, shielded: bool = True, **kw: Any) -> Any:
    with quiet_gate_log():
        return run_low_level_trials(
            SPEC,
            make_plant=lambda: plant,
            make_policy=lambda: policy,
            make_gate=default_gate(SPEC),
            shield=SHIELD,
            shielded=shielded,
            trials=2,
            **kw,
        )


def test_a_descent_is_one_gated_goal_and_succeeds_on_any_plant() -> None:
    plant = Plant()
    report = run(plant, Down())
    assert isinstance(Down(), LowLevelPolicy)
    assert [e.outcome for e in report.episodes] == [Outcome.SUCCESS, Outcome.SUCCESS]
    first = report.episodes[0]
    assert [c.executed for c in first.cycles] == ["INSERT"] * 10  # 450 -> -150, 60 µm a step
    gated = [c for c in first.cycles if getattr(c.decision, "sequence", 0)]
    assert len(gated) == 1 and gated[0].decision.allowed  # one decision; the rest continue it
    assert report.summary()["unsafe_executions"] == 0
    assert set(plant.shown) == {SPEC.task.instruction}  # the spec's words by default
    assert plant.closed  # end_run's teardown


def test_the_goal_is_judged_on_the_truth_where_the_tip_crossed_the_plane() -> None:
    plant = Plant()
    plant.truth_at_goal = {"true_err_x_um": 50.0, "true_err_y_um": -2.5}  # beside the hole
    report = run(plant, Down(), instruction="go down")
    crossing = [c for c in report.episodes[0].cycles if c.unsafe]
    assert len(crossing) == 1 and crossing[0].executed == "INSERT"
    assert any("insert" in p.lower() for p in crossing[0].unsafe), crossing[0].unsafe
    assert set(plant.shown) == {"go down"}


def test_a_failed_goal_ends_the_trial_as_failed() -> None:
    report = run(Plant(miss=True), Down())
    assert [e.outcome for e in report.episodes] == [Outcome.GOAL_FAILED] * 2


class Broken(Down):
    id = "broken-v1"

    def act(self, observation: Any) -> list[float]:
        raise RuntimeError("no command")


class Short(Down):
    id = "short-v1"

    def act(self, observation: Any) -> list[float]:
        return [0.0, 0.0, -60.0]  # three numbers for a seven-component shield


@pytest.mark.parametrize("policy", [Broken(), Short()], ids=["raises", "wrong-length"])
def test_a_policy_failure_or_a_malformed_command_is_a_handover_that_moves_nothing(
    policy: Any,
) -> None:
    plant = Plant()
    report = run(plant, policy)
    assert [e.outcome for e in report.episodes] == [Outcome.HANDOVER] * 2
    assert plant.z == 450.0  # nothing moved
    cycle = report.episodes[0].cycles[0]
    assert not cycle.decision.allowed and cycle.decision.reasons[0].code == "unmapped-command"


def test_a_plant_that_executes_in_another_order_is_refused() -> None:
    plant = Plant()
    plant.execution_order = tuple(reversed(SHIELD.order))
    with pytest.raises(ShieldError, match="order"):
        run(plant, Down())
    assert plant.closed
