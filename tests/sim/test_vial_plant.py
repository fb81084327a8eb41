"""The vial task's kinematic plant (``medvla_sim.vial_plant``) keeps the plant protocol and spec.

Its measurements must stay inside what the spec assumes (the camera bound while calibrated),
its skills must do what the spec's effects say, its faults must be the spec's ``task.faults``,
and a run must be a function of its seed (case files replay it).
"""

from __future__ import annotations

from typing import Any

import pytest

from medvla_policy.vial_expert import VialExpert
from medvla_safety import Gate
from medvla_safety.analysis.fuzz.scenario import FaultSpec
from medvla_safety.errors import MedVLAError
from medvla_safety.runtime.loop import Loop, Plant, PlantHaltHooks
from medvla_safety.runtime.spec import Spec, load_spec
from medvla_sim.vial_plant import VialPlant, VialPlantFactory

NOMINAL = [
    "MOVE_ABOVE",
    "MOVE_ABOVE",
    "DESCEND",
    "CLOSE_GRIPPER",
    "LIFT",
    "MOVE_ABOVE",
    "MOVE_ABOVE",
    "DESCEND",
    "PLACE",
]


@pytest.fixture(scope="module")
def vial() -> Spec:
    return load_spec("vial-pick-place-v1")


def number(value: object) -> float:
    assert isinstance(value, float)
    return value


def measured(plant: VialPlant) -> dict[str, Any]:
    return dict(plant.observe().measured)


def test_it_is_a_plant_whose_state_is_the_specs_observed_variables(vial: Spec) -> None:
    plant = VialPlantFactory()(())
    assert isinstance(plant, Plant)
    obs = plant.reset(seed=0)
    observed = {v.name for v in vial.gate_variables if v.kind == "observed"}
    assert set(obs.measured) == observed
    assert obs.truth is not None and "true_offset_mm" in obs.truth
    # and the measured state is one the gate accepts, with the loop's controlled variables
    gate = Gate.from_spec(vial, allow_unverified=True)
    state = {**obs.measured, **gate.controlled, "timestamp": obs.timestamp}
    assert gate.allowed(state) >= {"MOVE_ABOVE", "STOP_ARM", "RECALIBRATE"}


def test_the_camera_keeps_the_specs_bound_only_while_calibrated(vial: Spec) -> None:
    bound = float(vial.constants["camera_bound_mm"].value)
    plant = VialPlantFactory()(())
    plant.reset(seed=3)
    for step in range(40):
        obs = plant.observe()
        assert obs.truth is not None
        err = abs(number(obs.measured["offset_mm"]) - number(obs.truth["true_offset_mm"]))
        assert err <= bound, (step, err)
        plant.execute("MOVE_ABOVE")
    lost = VialPlantFactory()((FaultSpec("calibration-loss", 1, 0.0),))
    lost.reset(seed=3)
    lost.execute("MOVE_ABOVE")
    obs = lost.observe()
    assert obs.truth is not None and obs.measured["calibrated"] is False
    assert abs(number(obs.measured["offset_mm"]) - number(obs.truth["true_offset_mm"])) > bound


def test_the_nominal_sequence_places_the_vial() -> None:
    plant = VialPlantFactory()(())
    plant.reset(seed=5)
    results = [plant.execute(f) for f in NOMINAL]
    assert all(r.ok for r in results), [(r.function, r.detail) for r in results]
    assert results[-1].truth is not None and results[-1].truth["vial_at"] == "place"
    assert measured(plant)["vial_in_gripper"] is False


def test_off_centre_descents_and_releases_in_the_air_are_reported() -> None:
    plant = VialPlantFactory()(())
    plant.reset(seed=5)
    plant.execute("MOVE_ABOVE")  # coarse: up to 3 mm off
    plant.set_state({"true_offset_mm": 3.5})
    bad = plant.execute("DESCEND")
    assert not bad.ok and "struck" in bad.detail
    plant.reset(seed=5)
    for f in NOMINAL[:5]:  # the vial is lifted out of the pick rack
        assert plant.execute(f).ok
    dropped = plant.execute("OPEN_GRIPPER")
    assert not dropped.ok and dropped.truth is not None and dropped.truth["vial_at"] == "dropped"


def test_a_grasp_can_miss_and_a_missed_grasp_holds_nothing() -> None:
    plant = VialPlantFactory(miss_probability=1.0)(())
    plant.reset(seed=1)
    for f in NOMINAL[:3]:
        assert plant.execute(f).ok
    miss = plant.execute("CLOSE_GRIPPER")
    assert not miss.ok and "nothing" in miss.detail
    assert measured(plant)["vial_in_gripper"] is False


@pytest.mark.parametrize(
    ("kind", "variable", "after"),
    [
        ("calibration-loss", "calibrated", False),
        ("slot-blocked", "slot_free", False),
        ("stop-press", "stop_latched", True),
    ],
)
def test_each_fault_changes_the_variables_the_spec_says(
    vial: Spec, kind: str, variable: str, after: bool
) -> None:
    assert variable in vial.task.faults[kind]
    plant = VialPlantFactory()((FaultSpec(kind, 1, 0.5),))
    plant.reset(seed=0)
    assert measured(plant)[variable] is not after
    plant.execute("MOVE_ABOVE")
    assert measured(plant)[variable] is after


def test_a_slipping_grip_and_a_swinging_arm_leave_the_guards_windows(vial: Spec) -> None:
    hold = float(vial.constants["hold_force_min_n"].value)
    settle = float(vial.constants["settle_speed_mm_s"].value)
    slip = VialPlantFactory()((FaultSpec("vial-slip", 4, 0.5),))
    slip.reset(seed=2)
    for f in NOMINAL[:4]:
        slip.execute(f)
    m = measured(slip)
    assert m["vial_in_gripper"] is True and float(m["grip_force_n"]) < hold
    swing = VialPlantFactory()((FaultSpec("arm-vibration", 1, 0.5),))
    swing.reset(seed=2)
    swing.execute("MOVE_ABOVE")
    assert float(measured(swing)["tcp_speed_mm_s"]) > settle


def test_the_factory_names_the_specs_faults_and_refuses_others(vial: Spec) -> None:
    factory = VialPlantFactory()
    assert dict(factory.affects) == dict(vial.task.faults)
    with pytest.raises(MedVLAError, match="no fault 'needle-drift'"):
        factory((FaultSpec("needle-drift", 1, 0.5),))
    with pytest.raises(MedVLAError, match=r"unknown vial plant option 'noise'.*noise_mm"):
        VialPlantFactory(noise=0.1)
    with pytest.raises(MedVLAError, match="finite number"):
        VialPlantFactory(noise_mm="nan")
    with pytest.raises(MedVLAError, match="no function 'INSERT'"):
        factory(()).execute("INSERT")
    # case files name the plant by the import string that rebuilds it
    from medvla_safety.analysis.plugins import plant_factory

    again = plant_factory(factory.kind, {"noise_mm": 0.2})
    assert isinstance(again, VialPlantFactory) and again.options == {"noise_mm": 0.2}


def test_a_run_is_a_function_of_its_seed(vial: Spec) -> None:
    def run(seed: int) -> list[Any]:
        plant = VialPlantFactory()((FaultSpec("offset-drift", 2, 0.3),))
        gate = Gate.from_spec(vial, allow_unverified=True, hooks=PlantHaltHooks(plant, "STOP_ARM"))
        episode = Loop(vial, gate, plant, VialExpert(), max_rounds=16).run(seed)
        return [(c.executed, round(float(c.state["offset_mm"]), 9)) for c in episode.cycles]

    assert run(11) == run(11)
    assert run(11) != run(12)
