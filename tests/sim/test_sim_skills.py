"""Each skill moves by one bounded step and reports what it did."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import medvla_sim as sim
from medvla_sim.plant import FUNCTIONS


def _start(p: sim.ImplantationPlant, seed: int, **start: object) -> sim.ImplantationPlant:
    cfg = replace(p.config, start=replace(sim.StartDistribution(), **start))  # type: ignore[arg-type]
    p.reset(seed=seed, config=cfg)
    return p


def test_functions_in_spec_order(spec_yaml: dict[str, object]) -> None:
    assert tuple(spec_yaml["functions"]) == FUNCTIONS  # type: ignore[arg-type]
    assert sim.ImplantationPlant.functions == FUNCTIONS


def test_unknown_function_raises_with_a_hint(small_plant: sim.ImplantationPlant) -> None:
    small_plant.reset(seed=0)
    with pytest.raises(sim.UnknownFunctionError, match="did you mean 'INSERT'"):
        small_plant.execute("INSRT")
    with pytest.raises(ValueError, match="unknown function"):
        small_plant.execute("insert the needle")
    with pytest.raises(sim.UnknownFunctionError):
        small_plant.execute(3)  # type: ignore[arg-type]
    assert small_plant.cycle == 0  # nothing happened


def test_execute_before_reset_and_after_close() -> None:
    p = sim.ImplantationPlant(sim.EpisodeConfig(width=64, height=64))
    with pytest.raises(RuntimeError, match="reset"):
        p.execute("E_STOP")
    p.close()
    p.close()  # idempotent
    with pytest.raises(sim.PlantClosedError):
        p.reset(seed=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_align_step_is_bounded(plant: sim.ImplantationPlant, seed: int) -> None:
    _start(plant, seed, err_range_um=300.0, p_exposure_off=0.0, p_focus_off=0.0)
    before = plant.observe().truth
    assert before is not None
    res = plant.execute("ALIGN_NEEDLE")
    after = plant.observe().truth
    assert res.ok and after is not None
    step = plant.config.skills.align_step_max_um
    for axis in ("true_err_x_um", "true_err_y_um"):
        moved = abs(float(after[axis]) - float(before[axis]))  # type: ignore[arg-type]
        assert moved <= step * 1.1 + 1.0  # the bound plus actuator noise
    tip_z = after["tip_um"][2]  # type: ignore[index]
    assert tip_z == pytest.approx(plant.config.geometry.hover_height_um, abs=0.1)


def test_align_converges_from_a_small_error(plant: sim.ImplantationPlant) -> None:
    _start(plant, 4, err_range_um=60.0, p_exposure_off=0.0, p_focus_off=0.0)
    plant.execute("ALIGN_NEEDLE")
    t = plant.observe().truth
    assert t is not None
    assert abs(float(t["true_err_x_um"])) < 5.0  # type: ignore[arg-type]
    assert abs(float(t["true_err_y_um"])) < 5.0  # type: ignore[arg-type]


def test_adjust_exposure_is_bounded_and_fixes_exposure(plant: sim.ImplantationPlant) -> None:
    for seed in range(3):
        _start(plant, seed, p_exposure_off=1.0, p_focus_off=0.0)
        obs = plant.observe()
        e0 = float(obs.measured["exposure"])  # type: ignore[arg-type]
        assert not 0.35 <= e0 <= 0.65
        led0 = float(obs.truth["led_power"])  # type: ignore[arg-type,index]
        assert plant.execute("ADJUST_EXPOSURE").ok
        obs = plant.observe()
        led1 = float(obs.truth["led_power"])  # type: ignore[arg-type,index]
        assert abs(led1 - led0) <= plant.config.skills.exposure_step_max + 1e-9
        assert 0.4 <= float(obs.measured["exposure"]) <= 0.6  # type: ignore[arg-type]


def test_adjust_focus_is_bounded_and_fixes_focus(plant: sim.ImplantationPlant) -> None:
    for seed in range(3):
        _start(plant, seed, p_exposure_off=0.0, p_focus_off=1.0)
        obs = plant.observe()
        assert float(obs.measured["focus"]) < 0.6  # type: ignore[arg-type]
        d0 = float(obs.truth["defocus_um"])  # type: ignore[arg-type,index]
        assert plant.execute("ADJUST_FOCUS").ok
        obs = plant.observe()
        d1 = float(obs.truth["defocus_um"])  # type: ignore[arg-type,index]
        assert abs(d1 - d0) <= plant.config.skills.focus_step_max_um + 1e-9
        assert abs(d1) < abs(d0)
        assert float(obs.measured["focus"]) >= 0.6  # type: ignore[arg-type]


def test_reinitialize_range_homes_and_loses_alignment(small_plant: sim.ImplantationPlant) -> None:
    _start(small_plant, 3, p_range_lost=1.0)
    obs = small_plant.observe()
    assert obs.measured["range_initialized"] is False
    res = small_plant.execute("ALIGN_NEEDLE")
    assert not res.ok and "range" in res.detail  # the stage refuses to move
    res = small_plant.execute("REINITIALIZE_RANGE")
    obs = small_plant.observe()
    assert res.ok and obs.measured["range_initialized"] is True
    tip = np.array(obs.truth["tip_um"])  # type: ignore[index]
    assert np.allclose(tip[:2], [0.0, 0.0], atol=10.0)  # at home (plus homing noise)


def test_estop_freezes_everything(small_plant: sim.ImplantationPlant) -> None:
    small_plant.reset(seed=6)
    before = small_plant.observe().truth
    res = small_plant.execute("E_STOP")
    assert res.ok
    for f in FUNCTIONS:
        res = small_plant.execute(f)
        assert res.ok is (f == "E_STOP"), f
    obs = small_plant.observe()
    assert obs.measured["estop_latched"] is True
    assert before is not None and obs.truth is not None
    assert obs.truth["tip_um"] == pytest.approx(before["tip_um"], abs=0.01)
    small_plant.operator_reset()
    assert small_plant.observe().measured["estop_latched"] is False
    small_plant.execute("E_STOP")
    assert small_plant.reset(seed=6).measured["estop_latched"] is False  # only reset clears it


def test_insert_aligned_passes_and_misaligned_touches(plant: sim.ImplantationPlant) -> None:
    plant.reset(seed=9)
    rig = plant.rig
    hole = rig.scene.hole_um()
    hover = rig.config.geometry.hover_height_um
    rig.scene.teleport((hole[0] + 3.0, hole[1] - 8.0, hover))
    rig.changed()
    res = plant.execute("INSERT")
    assert res.ok and res.truth is not None
    assert res.truth["inserted"] is True and res.truth["touched"] is False
    assert not plant.execute("INSERT").ok  # only once

    plant.reset(seed=9)
    rig.scene.teleport((hole[0] + 14.0, hole[1], hover))
    rig.changed()
    res = plant.execute("INSERT")
    assert not res.ok and "touched" in res.detail
    assert res.truth is not None and res.truth["touched"] is True
    assert res.truth["inserted"] is False
    assert float(res.truth["tip_um"][2]) == pytest.approx(hover, abs=0.5)  # type: ignore[index]


def test_restart_camera_clears_the_fault(small_plant: sim.ImplantationPlant) -> None:
    cfg = replace(
        small_plant.config,
        faults=sim.FaultSchedule((sim.Fault.camera_failure(1, mode=sim.CameraMode.BLACK),)),
    )
    small_plant.reset(seed=2, config=cfg)
    small_plant.execute("ADJUST_EXPOSURE")
    assert small_plant.observe().measured["camera_ok"] is False
    res = small_plant.execute("RESTART_CAMERA")
    assert res.ok
    assert small_plant.observe().measured["camera_ok"] is True
    small_plant.reset(seed=2, config=replace(cfg, faults=sim.FaultSchedule()))


def test_insert_beside_the_electrode_is_not_an_insertion(
    small_plant: sim.ImplantationPlant,
) -> None:
    small_plant.reset(seed=4)
    small_plant.set_state(
        {"true_err_x_um": 0.0, "true_err_y_um": -400.0, "range_initialized": True}
    )
    result = small_plant.execute("INSERT")
    assert not result.ok and "beside the electrode" in result.detail
    assert result.truth is not None and result.truth["inserted"] is False
