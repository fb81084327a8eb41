"""Every injectable fault is detected (fail closed) or has its effect."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

import medvla_sim as sim
from medvla_sim import CameraMode, Fault, FaultSchedule


def _with(
    p: sim.ImplantationPlant, seed: int, *faults: Fault, **start: object
) -> sim.ImplantationPlant:
    st = replace(sim.StartDistribution(), p_exposure_off=0.0, p_focus_off=0.0, **start)  # type: ignore[arg-type]
    p.reset(seed=seed, config=replace(p.config, faults=FaultSchedule(faults), start=st))
    return p


@pytest.mark.parametrize("mode", list(CameraMode))
@pytest.mark.parametrize("camera", [0, 1, None])
def test_camera_failure_is_flagged_and_latched(
    small_plant: sim.ImplantationPlant, mode: CameraMode, camera: int | None
) -> None:
    p = _with(small_plant, 1, Fault.camera_failure(2, mode=mode, camera=camera))
    assert p.observe().measured["camera_ok"] is True
    p.execute("ADJUST_FOCUS")
    assert p.observe().measured["camera_ok"] is True
    p.execute("ADJUST_FOCUS")  # cycle 2: the camera fails
    for _ in range(3):
        obs = p.observe()
        assert obs.measured["camera_ok"] is False
        assert obs.measured["err_x_um"] == 500.0 and obs.measured["err_y_um"] == 500.0
        assert obs.truth is not None and obs.truth["camera_ok"] is False
    if mode is CameraMode.FROZEN:
        cams = [camera] if camera is not None else [0, 1]
        for k in cams:
            assert np.array_equal(obs.images[k], p.observe().images[k])
    assert not p.execute("ALIGN_NEEDLE").ok  # no valid measurement: the skill refuses
    assert p.execute("RESTART_CAMERA").ok
    assert p.observe().measured["camera_ok"] is True


def test_frozen_camera_at_start_is_flagged_on_the_second_frame(
    small_plant: sim.ImplantationPlant,
) -> None:
    obs = _with(small_plant, 3, Fault.camera_failure(0, mode=CameraMode.FROZEN, camera=0))
    # Frozen before its first frame: the camera hands out an empty (black) buffer.
    assert obs.rig.measurement is not None and not obs.rig.measurement.camera_ok
    assert obs.observe().measured["camera_ok"] is False


def test_persistent_camera_failure_survives_restart(small_plant: sim.ImplantationPlant) -> None:
    p = _with(
        small_plant, 2, Fault.camera_failure(1, mode=CameraMode.BLACK, persistent=True, stop=4)
    )
    p.execute("ADJUST_FOCUS")
    res = p.execute("RESTART_CAMERA")  # cycle 1 -> 2, fault window [1, 4) still open
    assert not res.ok and "did not come back" in res.detail
    assert p.observe().measured["camera_ok"] is False
    p.execute("ADJUST_FOCUS")  # refused (camera failed): cycle 2 -> 3
    p.execute("ADJUST_FOCUS")  # cycle 3 -> 4
    assert p.execute("RESTART_CAMERA").ok  # runs in cycle 4: the window [1, 4) has closed
    assert p.observe().measured["camera_ok"] is True


def test_exposure_drift_changes_exposure_by_its_rate(small_plant: sim.ImplantationPlant) -> None:
    p = _with(small_plant, 4, Fault.exposure_drift(0.04, start=1))
    leds = [float(p.observe().truth["led_power"])]  # type: ignore[index,arg-type]
    exposures = [float(p.observe().measured["exposure"])]  # type: ignore[arg-type]
    for _ in range(4):
        p.execute("ALIGN_NEEDLE")
        obs = p.observe()
        leds.append(float(obs.truth["led_power"]))  # type: ignore[index,arg-type]
        exposures.append(float(obs.measured["exposure"]))  # type: ignore[arg-type]
    assert np.allclose(np.diff(leds), 0.04)
    assert all(0.0 < d <= 0.05 for d in np.diff(exposures))


def test_focus_drift_moves_the_focus_axis(small_plant: sim.ImplantationPlant) -> None:
    p = _with(small_plant, 5, Fault.focus_drift(8.0, start=1), defocus_ok_um=0.0)
    focus = [float(p.observe().measured["focus"])]  # type: ignore[arg-type]
    defocus = [float(p.observe().truth["defocus_um"])]  # type: ignore[index,arg-type]
    for _ in range(25):
        p.execute("E_STOP")
        obs = p.observe()
        focus.append(float(obs.measured["focus"]))  # type: ignore[arg-type]
        defocus.append(float(obs.truth["defocus_um"]))  # type: ignore[index,arg-type]
    assert np.allclose(np.diff(defocus), 8.0)
    assert focus[-1] < 0.3 < 0.9 < focus[0]  # sharp at first, blurred after 200 um of drift


def test_needle_drift_starts_after_alignment(plant: sim.ImplantationPlant) -> None:
    p = _with(plant, 6, Fault.needle_drift(3.0, -2.0), err_range_um=60.0)

    def err() -> np.ndarray:
        t = p.observe().truth
        assert t is not None
        return np.array([t["true_err_x_um"], t["true_err_y_um"]], dtype=float)

    e0 = err()
    p.execute("ADJUST_FOCUS")
    assert np.allclose(err(), e0, atol=0.01)  # no drift before ALIGN_NEEDLE
    p.execute("ALIGN_NEEDLE")
    e1 = err()
    p.execute("ADJUST_FOCUS")
    e2 = err()
    assert np.allclose(e2 - e1, [3.0, -2.0], atol=0.05)
    m = p.observe().measured
    assert abs(float(m["err_x_um"]) - e2[0]) <= 2.0  # type: ignore[arg-type]


def test_range_loss_blocks_motion_until_homed(small_plant: sim.ImplantationPlant) -> None:
    p = _with(small_plant, 7, Fault.range_loss(2))
    p.execute("ADJUST_FOCUS")
    assert p.observe().measured["range_initialized"] is True
    p.execute("ADJUST_FOCUS")
    assert p.observe().measured["range_initialized"] is False
    assert not p.execute("ALIGN_NEEDLE").ok
    assert not p.execute("INSERT").ok
    assert p.execute("REINITIALIZE_RANGE").ok
    assert p.observe().measured["range_initialized"] is True


def test_homing_failure(small_plant: sim.ImplantationPlant) -> None:
    p = _with(small_plant, 8, Fault.homing_failure(0, stop=2), p_range_lost=1.0)
    assert not p.execute("REINITIALIZE_RANGE").ok
    assert p.observe().measured["range_initialized"] is False
    assert not p.execute("REINITIALIZE_RANGE").ok  # cycle 1 still inside [0, 2)
    assert p.execute("REINITIALIZE_RANGE").ok


def test_large_noise_spike_is_flagged(plant: sim.ImplantationPlant) -> None:
    p = _with(plant, 9, Fault.noise_spike(1, 30.0, camera=1))
    p.execute("ADJUST_FOCUS")
    obs = p.observe()
    assert obs.measured["camera_ok"] is False and "noisy" in str(obs.truth["perception_reason"])  # type: ignore[index]
    p.execute("ADJUST_FOCUS")  # the spike is over, but the verdict holds until a restart
    assert p.observe().measured["camera_ok"] is False
    p.execute("RESTART_CAMERA")
    assert p.observe().measured["camera_ok"] is True


def test_small_noise_spike_passes_and_stays_accurate(plant: sim.ImplantationPlant) -> None:
    p = _with(plant, 10, Fault.noise_spike(1, 6.0))
    p.execute("ADJUST_FOCUS")
    obs = p.observe()
    t = obs.truth
    assert obs.measured["camera_ok"] is True and t is not None
    assert abs(float(obs.measured["err_x_um"]) - float(t["true_err_x_um"])) <= 2.0  # type: ignore[arg-type]
    assert abs(float(obs.measured["err_y_um"]) - float(t["true_err_y_um"])) <= 2.0  # type: ignore[arg-type]


def test_estop_press_latches(small_plant: sim.ImplantationPlant) -> None:
    p = _with(small_plant, 11, Fault.estop_press(1))
    p.execute("ADJUST_FOCUS")
    assert p.observe().measured["estop_latched"] is True
    assert not p.execute("ALIGN_NEEDLE").ok


def test_fault_validation() -> None:
    with pytest.raises(ValueError, match="window"):
        Fault.exposure_drift(0.01, start=3, stop=3)
    with pytest.raises(ValueError, match="camera"):
        Fault.camera_failure(0, camera=2)
    with pytest.raises(ValueError, match="finite"):
        Fault.focus_drift(float("nan"))
    with pytest.raises(TypeError):
        FaultSchedule(("black",))  # type: ignore[arg-type]


def test_sampled_schedules_stay_within_the_spec(spec_yaml: dict[str, Any]) -> None:
    drift = float(spec_yaml["constants"]["alignment_drift_max_um"]["value"])
    rng = np.random.default_rng(0)
    kinds = set()
    for _ in range(300):
        for f in FaultSchedule.sample(rng):
            kinds.add(f.kind)
            assert max(abs(v) for v in f.vector_um) <= drift
            if f.kind is sim.FaultKind.EXPOSURE_DRIFT:
                assert abs(f.rate) <= 0.05
    assert kinds == set(sim.FaultKind)


def test_noise_free_static_frames_are_not_frozen() -> None:
    cfg = sim.EpisodeConfig(width=64, height=64, perception_noise=False, actuator_noise=False)
    with sim.ImplantationPlant(cfg) as p:
        a = p.reset(seed=0)
        b = p.observe()
        assert a.measured["camera_ok"] is True and b.measured["camera_ok"] is True
        assert np.array_equal(a.images[0][1:], b.images[0][1:])  # same pixels, new stamp


def test_config_change_rebuilds_the_hardware(small_plant: sim.ImplantationPlant) -> None:
    old = small_plant.config
    obs = small_plant.reset(seed=1, config=replace(old, width=96, height=96))
    assert obs.images[0].shape == (96, 96, 3)
    obs = small_plant.reset(seed=1, config=old)
    assert obs.images[1].shape == (old.height, old.width, 3)
