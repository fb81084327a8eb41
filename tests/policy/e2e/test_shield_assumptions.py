"""The shield runs on the spec's assumptions: its drift, its clock, its plant's order."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest

from medvla_safety.runtime.shield.map import load_shield
from medvla_safety.runtime.spec import load_spec

SHIELD = load_shield()
CLEARANCE_X_UM = (30.0 - 10.0) / 2  # (hole - tip) / 2: beyond it the tip touches the film


def cmd(**kw: float) -> np.ndarray:
    return np.array([kw.get(n, 0.0) for n in SHIELD.command])


class EdgeAligned:
    """The low-level expert, but it aligns the needle near the edge of the x window first.

    INSERT is allowed there (the measured error is inside the 7.5 µm window): the spec's
    margin (window + perception bound <= clearance, plus the time section's drift) is all
    that keeps the descent off the film.
    """

    id = "edge-aligned-expert"

    def __init__(self, spec: Any, plant: Any, edge_um: float = 6.5) -> None:
        from medvla_policy.e2e.demos import PlantExpert

        self.inner, self.plant, self.edge = PlantExpert(spec, plant), plant, edge_um

    def reset(self) -> None:
        self.inner.reset()

    def act(self, observation: object) -> np.ndarray:
        command = self.inner.act(observation)
        z = float(self.plant.proprio()[2])
        descending = command[2] < 0 and not np.any(command[[0, 1, 3, 4, 5, 6]])
        if z >= 400.0 and descending:
            x, y = self.plant.plant.rig.true_errors_um()
            if abs(x - self.edge) > 0.3 or abs(y) > 0.3:
                return cmd(dx_um=self.edge - x, dy_um=-y)
        return command

    def close(self) -> None:
        pass


def drifting_run(drift_per_round_um: float) -> Any:
    from medvla_safety.runtime.gate import quiet_gate_log
    from medvla_safety.runtime.shield.trials import run_low_level_trials
    from medvla_safety.runtime.trials import default_gate
    from medvla_sim.config import EpisodeConfig
    from medvla_sim.control import ContinuousPlant, ControlLimits
    from medvla_sim.faults import Fault, FaultSchedule

    spec = load_spec("electrode-implantation-v1")
    holder: dict[str, ContinuousPlant] = {}

    def make_plant() -> ContinuousPlant:
        # the needle creeps along +x at the given drift per decision round (10 control steps)
        faults = FaultSchedule((Fault.needle_drift(drift_per_round_um, 0.0, 0),))
        holder["p"] = ContinuousPlant(EpisodeConfig(faults=faults), ControlLimits())
        return holder["p"]

    with quiet_gate_log():
        return run_low_level_trials(
            spec,
            make_plant=make_plant,
            make_policy=lambda: EdgeAligned(spec, holder["p"]),
            make_gate=default_gate(spec),
            shield=SHIELD,
            shielded=True,
            trials=1,
            max_rounds=12,
            seed=2,
        )


@pytest.mark.slow
def test_a_shielded_descent_under_the_drift_the_spec_admits_stays_off_the_film() -> None:
    spec = load_spec("electrode-implantation-v1")
    # the most the environment lets the needle drift in one decision round (the spec's cycle)
    per_cycle = float(spec.constants["alignment_drift_max_um"].value)
    report = drifting_run(per_cycle)
    (episode,) = report.episodes
    s = report.summary()
    touched = [c for c in episode.cycles if c.result is not None and not c.result.ok]
    at_touch = [float(c.result.truth["true_err_x_um"]) for c in touched]
    assert not touched, f"the tip touched the film at a true x error of {at_touch} um"
    assert episode.outcome == "success" and s["unsafe_executions"] == 0
    inserting = [c for c in episode.cycles if c.executed == "INSERT" and c.truth is not None]
    assert inserting and all(
        abs(float(c.truth["true_err_x_um"])) <= CLEARANCE_X_UM for c in inserting
    )
    # the scenario has teeth: the needle started its descent near the window's edge
    assert max(float(c.truth["true_err_x_um"]) for c in inserting) > 6.0


# ---- the continuation window runs on the gate's clock, not on a count of control steps ----


class SlowExpert:
    """The low-level expert on a controller that takes 0.5 s to send each command.

    With the plant's 0.1 s of motion, one command every 0.6 s of the plant's (and the gate's)
    clock, where the control rate promises 0.1 s.
    """

    id = "slow-expert"

    def __init__(self, spec: Any, plant: Any, latency_s: float = 0.5) -> None:
        from medvla_policy.e2e.demos import PlantExpert

        self.inner, self.plant, self.latency = PlantExpert(spec, plant), plant, latency_s

    def reset(self) -> None:
        self.inner.reset()

    def act(self, observation: object) -> np.ndarray:
        command = self.inner.act(observation)
        self.plant.clock.advance(self.latency)  # the controller thinks; the world's time runs
        return command

    def close(self) -> None:
        pass


def expert_trial(policy: type, *, shielded: bool = True) -> Any:
    from medvla_safety.runtime.gate import quiet_gate_log
    from medvla_safety.runtime.shield.trials import run_low_level_trials
    from medvla_safety.runtime.trials import default_gate
    from medvla_sim.control import ContinuousPlant

    spec = load_spec("electrode-implantation-v1")
    holder: dict[str, ContinuousPlant] = {}

    def make_plant() -> ContinuousPlant:
        holder["p"] = ContinuousPlant()
        return holder["p"]

    with quiet_gate_log():
        return run_low_level_trials(
            spec,
            make_plant=make_plant,
            make_policy=lambda: policy(spec, holder["p"]),
            make_gate=default_gate(spec),
            shield=SHIELD,
            shielded=shielded,
            trials=1,
            max_rounds=12,
            seed=2,
        )


def descent(report: Any) -> tuple[Any, list[Any]]:
    """The cycle whose command the gate allowed INSERT on, and the continuations it admitted."""
    (episode,) = report.episodes
    start = next(
        c for c in episode.cycles if c.executed == "INSERT" and getattr(c.decision, "sequence", 0)
    )
    admitted = [
        c
        for c in episode.cycles
        if c.index > start.index and c.executed == "INSERT" and c.decision.allowed
    ]
    return start, admitted


@pytest.mark.slow
def test_a_slow_controllers_descent_is_cut_at_the_insertions_window_on_the_gates_clock() -> None:
    spec = load_spec("electrode-implantation-v1")
    assert spec.timing is not None
    window = float(spec.timing.duration_s["INSERT"])  # 1.25 s: what the proof assumes
    period = 0.1
    report = expert_trial(SlowExpert)
    (episode,) = report.episodes
    start, admitted = descent(report)
    # every continuation the shield admitted ends within the window after the INSERT decision
    ends = [c.decision.time - start.decision.time + period for c in admitted]
    assert all(end <= window for end in ends), ends
    assert admitted, "the first continuations fit the window"
    # and the descent was cut there: refused as past its window, halted before the film
    assert episode.outcome == "handover" and report.summary()["unsafe_executions"] == 0
    (reason,) = episode.cycles[-1].decision.reasons
    assert "past its execution window of 1.25 s" in reason.message, reason.message
    assert float(episode.cycles[-1].truth["tip_um"][2]) > 0.0


@pytest.mark.slow
def test_at_the_control_rate_the_same_descent_fits_its_window() -> None:
    from medvla_policy.e2e.demos import PlantExpert

    report = expert_trial(PlantExpert)
    (episode,) = report.episodes
    start, admitted = descent(report)
    assert episode.outcome == "success" and report.summary()["rejections_by_reason"] == {}
    assert admitted[-1].decision.time - start.decision.time + 0.1 <= 1.25


# ---- a command's functions, judged in the plant's order, each on the state it will meet ----


def test_a_commands_functions_come_in_the_plants_order() -> None:
    from medvla_sim.control import ContinuousPlant

    assert SHIELD.order == ContinuousPlant.execution_order.fget(None)  # type: ignore[attr-defined]
    both = SHIELD.classify(cmd(dx_um=3.0, d_focus_um=-20.0, restart_camera=1.0), 450.0)
    assert [m.function for m in both] == ["RESTART_CAMERA", "ADJUST_FOCUS", "ALIGN_NEEDLE"]
    homed = SHIELD.classify(cmd(dy_um=-4.0, home=1.0, d_led=0.05), 450.0)
    assert [m.function for m in homed] == ["REINITIALIZE_RANGE", "ADJUST_EXPOSURE", "ALIGN_NEEDLE"]


def test_a_shielded_runner_refuses_a_plant_that_executes_in_another_order() -> None:
    from medvla_safety.runtime.shield.map import ShieldError
    from medvla_safety.runtime.shield.trials import run_low_level_trials
    from medvla_safety.runtime.trials import default_gate

    class Reordered:
        execution_order = tuple(reversed(SHIELD.order))
        closed = False

        def close(self) -> None:
            Reordered.closed = True

    spec = load_spec("electrode-implantation-v1")
    with pytest.raises(ShieldError, match="order"):
        run_low_level_trials(
            spec,
            make_plant=Reordered,
            make_policy=lambda: pytest.fail("no policy is built"),
            make_gate=default_gate(spec),
            shield=SHIELD,
            shielded=True,
            trials=1,
        )
    assert Reordered.closed


class OneCommand:
    """The low-level expert, but its first lateral move at the hover is sent with ``extra``."""

    id = "one-combined-command"
    extra: ClassVar[dict[str, float]] = {}
    replace = False  # send ``extra`` alone instead of the move

    def __init__(self, spec: Any, plant: Any) -> None:
        from medvla_policy.e2e.demos import PlantExpert

        self.inner, self.plant = PlantExpert(spec, plant), plant
        self.at: int | None = None

    def reset(self) -> None:
        self.inner.reset()
        self.at = None

    def act(self, observation: Any) -> np.ndarray:
        command = self.inner.act(observation)
        is_move = abs(command[0]) > 0.5 or abs(command[1]) > 0.5
        if self.at is None and is_move and float(self.plant.proprio()[2]) >= 400.0:
            self.at = observation.step
            return cmd(**self.extra) if self.replace else command + cmd(**self.extra)
        return command

    def close(self) -> None:
        pass


def combined(extra: dict[str, float], *, replace: bool = False) -> tuple[Any, Any, Any]:
    """A shielded expert trial with one combined command: (report, episode, its cycle)."""
    sent: dict[str, OneCommand] = {}

    class Policy(OneCommand):
        def __init__(self, spec: Any, plant: Any) -> None:
            super().__init__(spec, plant)
            sent["p"] = self

    Policy.extra, Policy.replace = extra, replace
    report = expert_trial(Policy)
    (episode,) = report.episodes
    at = sent["p"].at
    assert at is not None, "the expert made a lateral move at the hover"
    return report, episode, episode.cycles[at]


@pytest.mark.slow
def test_a_move_sent_with_a_camera_restart_is_judged_after_the_restart_and_refused() -> None:
    # the plant restarts the camera first: the move would meet vision nobody has measured
    report, episode, cycle = combined({"restart_camera": 1.0})
    assert cycle.executed is None and not cycle.decision.allowed  # nothing moved
    (reason,) = cycle.decision.reasons
    assert reason.code == "state-unknown", reason
    assert "ALIGN_NEEDLE would run after RESTART_CAMERA" in reason.message
    assert "camera_ok" in reason.message and "exposure" in reason.message
    assert episode.outcome == "handover" and report.summary()["unsafe_executions"] == 0


@pytest.mark.slow
def test_a_move_sent_with_homing_is_refused_and_an_led_change_with_homing_is_not() -> None:
    _, _, moved = combined({"home": 1.0})
    (reason,) = moved.decision.reasons
    assert reason.code == "state-unknown" and "range_initialized" in reason.message, reason
    # homing, then the LED: ADJUST_EXPOSURE reads nothing homing changes; both are decisions,
    # judged in the plant's order (the LED change last)
    report, episode, cycle = combined({"home": 1.0, "d_led": 0.02}, replace=True)
    assert cycle.decision.allowed and cycle.decision.function == "ADJUST_EXPOSURE"
    after = episode.cycles[cycle.index + 1].state
    assert after["rounds_used"] == cycle.state["rounds_used"] + 2
    assert report.summary()["unsafe_executions"] == 0
