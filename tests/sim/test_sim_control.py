"""The low-level plant under the simulator's faults, timed in decision rounds like simulate's."""

from __future__ import annotations

import numpy as np
import pytest

from medvla_sim.config import EpisodeConfig
from medvla_sim.control import ContinuousPlant, per_step_faults
from medvla_sim.faults import Fault, FaultSchedule


def plant_with(*faults: Fault) -> ContinuousPlant:
    return ContinuousPlant(EpisodeConfig(width=64, height=64, faults=FaultSchedule(faults)))


def test_fault_windows_and_drifts_are_retimed_in_control_steps() -> None:
    (f,) = per_step_faults(FaultSchedule((Fault.needle_drift(2.0, -4.0, 1, stop=3),)), 10)
    assert (f.start, f.stop, f.vector_um, f.after) == (10, 30, (0.2, -0.4), "ALIGN_NEEDLE")
    assert per_step_faults(FaultSchedule(), 10).faults == ()


def test_a_camera_failure_at_round_one_blinds_the_low_level_plant_from_step_ten() -> None:
    plant = plant_with(Fault.camera_failure(1))
    try:
        obs = plant.reset(seed=3)
        seen = [bool(obs.observation.measured["camera_ok"])]
        for _ in range(12):
            plant.step(np.zeros(7))
            seen.append(bool(plant.observe().observation.measured["camera_ok"]))
        assert seen[:10] == [True] * 10 and seen[10:] == [False] * 3
        plant.step(np.array([0, 0, 0, 0, 0, 1.0, 0]))  # the camera restart event recovers it
        assert plant.observe().observation.measured["camera_ok"] is True
    finally:
        plant.close()


@pytest.mark.parametrize(
    ("fault", "index", "sign"),
    [(Fault.exposure_drift(0.1, 1), 3, 1.0), (Fault.focus_drift(50.0, 1), 4, 1.0)],
)
def test_drifts_move_as_fast_in_plant_time_as_at_function_level(
    fault: Fault, index: int, sign: float
) -> None:
    plant = plant_with(fault)
    try:
        before = plant.reset(seed=1).proprio[index]
        for _ in range(20):  # two rounds: drift from step 10, one round's worth by step 20
            plant.step(np.zeros(7))
        moved = plant.proprio()[index] - before
        assert sign * moved == pytest.approx(sign * fault.rate * 11 / 10, rel=0.05)
    finally:
        plant.close()


def test_range_loss_refuses_stage_motion_from_its_round() -> None:
    plant = plant_with(Fault.range_loss(1))
    try:
        plant.reset(seed=2)
        assert plant.step(np.array([5.0, 0, 0, 0, 0, 0, 0])).moved
        for _ in range(9):
            plant.step(np.zeros(7))
        report = plant.step(np.array([5.0, 0, 0, 0, 0, 0, 0]))
        assert not report.moved and "not initialised" in report.refused
    finally:
        plant.close()


def test_the_plant_executes_a_command_in_its_declared_order_on_its_own_clock() -> None:
    from medvla_sim.control import EXECUTION_ORDER, PlantClock

    plant = ContinuousPlant(EpisodeConfig(width=64, height=64, actuator_noise=False))
    try:
        assert plant.execution_order == EXECUTION_ORDER and isinstance(plant.clock, PlantClock)
        plant.reset(seed=3)
        home = plant.plant.rig.home_um
        t0 = plant.observe().observation.timestamp
        command = np.zeros(7)
        command[6], command[0] = 1.0, 20.0  # homing, and a 20 um move along x
        plant.step(command)
        x = float(plant.proprio()[0])
        # homing ran first, then the move: the stage is 20 um from home, not at home
        assert x == pytest.approx(home[0] + 20.0, abs=1e-6)
        # one command is one control period of the plant's time, whatever the host's speed
        assert plant.observe().observation.timestamp == pytest.approx(t0 + 0.1)
    finally:
        plant.close()
