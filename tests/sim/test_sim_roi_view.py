"""The ROI readout (medvla_sim.roi_view) and the ROI crop (medvla_policy.roi) on rendered frames.

The readout is additive (the plant's own frames do not change), follows the microscope's LED
and focus, applies the cameras' faults, and the crop it feeds is placed by the calibration,
never on the needle.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest

from medvla_policy.roi import RoiLayout, build_roi, frame_noise_dn
from medvla_sim.config import OpticsConfig
from medvla_sim.faults import CameraMode
from medvla_sim.imaging import noise_sigma, read_stamp
from medvla_sim.microscope import CameraState, Microscope
from medvla_sim.roi_view import RoiReadout
from medvla_sim.scene import Geometry, Scene

WINDOW = RoiLayout().readout_window(512, 512)
HEALTHY = (CameraState(), CameraState())
ScopePair = tuple[Scene, Microscope, RoiReadout]


@pytest.fixture(scope="module")
def rig() -> Iterator[ScopePair]:
    scene = Scene(Geometry(), 128, 128)
    scope = Microscope(scene, 128, 128, OpticsConfig())
    readout = RoiReadout(scope, 512)
    yield scene, scope, readout
    readout.close()
    scope.close()


def place(
    scene: Scene, scope: Microscope, hole: tuple[float, float], err: tuple[float, float]
) -> None:
    scene.set_hole_offset(*hole)
    scene.teleport((hole[0] + err[0], hole[1] + err[1], scene.geometry.hover_height_um))
    scope.set_led(0.5)
    scope.set_defocus(0.0)
    scope.invalidate()


def needle_and_hole_columns(img: np.ndarray, tip_rows: int) -> tuple[float, float]:
    y = img.astype(np.float64).mean(axis=-1)
    tip, hole = y[:tip_rows], y[tip_rows:]
    dark = np.maximum(np.median(tip) - tip - 10, 0).sum(axis=0)
    mid = hole[:, 60:116]
    bright = np.maximum(mid - np.median(mid, axis=1, keepdims=True) - 3, 0).sum(axis=0)
    cols = np.arange(y.shape[1], dtype=float)
    return float((dark * cols).sum() / dark.sum()), 60 + float(
        (bright * cols[:56]).sum() / bright.sum()
    )


def test_layout_defaults_match_the_plant_geometry() -> None:
    g, layout = Geometry(), RoiLayout()
    assert (layout.fov_um, layout.view_bottom_um, layout.view_tilt_deg) == (
        g.fov_um,
        g.view_bottom_um,
        g.view_tilt_deg,
    )
    assert layout.hover_height_um == g.hover_height_um


def test_the_readout_delivers_stamped_windows_and_a_healthy_roi(rig: ScopePair) -> None:
    scene, scope, readout = rig
    place(scene, scope, (5.0, -5.0), (12.0, -8.0))
    readout.forget_frames(reset_counters=True)
    a = readout.capture(np.random.default_rng(0), HEALTHY, 2.0, WINDOW)
    b = readout.capture(np.random.default_rng(1), HEALTHY, 2.0, WINDOW)
    assert a[0].shape == (273, 176, 3) and a[0].dtype == np.uint8
    assert [read_stamp(f) for f in (*a, *b)] == [1, 1, 2, 2]
    first = build_roi(a)
    second = build_roi(b, previous_counters=first.counters)
    assert first.status == second.status == ("ok", "ok")
    assert first.pixel_um == readout.pixel_um == pytest.approx(1000 / 512)


def test_the_readout_leaves_the_plant_frames_unchanged() -> None:
    def frames(with_readout: bool) -> tuple[np.ndarray, np.ndarray]:
        scene = Scene(Geometry(), 128, 128)
        scope = Microscope(scene, 128, 128, OpticsConfig())
        place(scene, scope, (3.0, 4.0), (20.0, -10.0))
        readout = RoiReadout(scope, 512) if with_readout else None
        if readout is not None:
            readout.capture(np.random.default_rng(9), HEALTHY, 2.0, WINDOW)
        out = scope.capture(np.random.default_rng(0), HEALTHY, 2.0)
        if readout is not None:
            readout.close()
        scope.close()
        return out

    for x, y in zip(frames(False), frames(True), strict=True):
        np.testing.assert_array_equal(x, y)


def test_the_crop_is_placed_by_the_calibration_not_on_the_needle(rig: ScopePair) -> None:
    scene, scope, readout = rig
    cols = {}
    for dx in (0.0, 20.0):
        place(scene, scope, (0.0, 0.0), (dx, 0.0))
        roi = build_roi(readout.render_clean(WINDOW))
        cols[dx] = needle_and_hole_columns(roi.images[0], roi.tip_rows)
    # the needle moves across the fixed window by 20 µm / 1.95 µm per pixel; the hole stays
    assert cols[20.0][0] - cols[0.0][0] == pytest.approx(20.0 / readout.pixel_um, abs=0.3)
    assert cols[20.0][1] == pytest.approx(cols[0.0][1], abs=0.05)
    # with the needle at the nominal hole, both sit at the window's centre column
    assert cols[0.0][0] == pytest.approx(87.5, abs=0.3)


def test_states_with_the_same_frames_give_the_same_crop(rig: ScopePair) -> None:
    scene, scope, readout = rig
    place(scene, scope, (4.0, 2.0), (10.0, 10.0))
    first = build_roi(readout.render_clean(WINDOW))
    scene.data.ctrl[:3] += 0.05  # a hidden variable (the motors' target) the cameras do not see
    second = build_roi(readout.render_clean(WINDOW))
    assert first.sha256 == second.sha256


def test_full_render_and_readout_window_crop_the_same_pixels(rig: ScopePair) -> None:
    scene, scope, readout = rig
    place(scene, scope, (-6.0, 9.0), (-15.0, 25.0))
    full = build_roi(readout.render_clean((0, 512, 0, 512)))
    window = build_roi(readout.render_clean(WINDOW))
    assert full.sha256 == window.sha256


def test_the_readout_follows_the_led_and_the_focus(rig: ScopePair) -> None:
    scene, scope, readout = rig
    place(scene, scope, (0.0, 0.0), (0.0, 0.0))
    sharp = readout.capture(np.random.default_rng(0), HEALTHY, 0.0, WINDOW)[0]
    scope.set_led(0.25)
    dim = readout.capture(np.random.default_rng(0), HEALTHY, 0.0, WINDOW)[0]
    assert dim[1:].mean() == pytest.approx(sharp[1:].mean() / 2, rel=0.1)
    scope.set_led(0.5)
    scope.set_defocus(100.0)  # blur σ = 6 µm
    blurred = readout.capture(np.random.default_rng(0), HEALTHY, 0.0, WINDOW)[0]
    grad = [float((np.diff(f[1:].astype(float), axis=1) ** 2).mean()) for f in (sharp, blurred)]
    assert grad[1] < 0.5 * grad[0]  # gradient energy falls with blur


@pytest.mark.parametrize(
    ("mode", "status"),
    [(CameraMode.BLACK, "black"), (CameraMode.NOISY, "noisy"), (CameraMode.FROZEN, "frozen")],
)
def test_a_failed_camera_gives_a_flagged_roi(rig: ScopePair, mode: CameraMode, status: str) -> None:
    scene, scope, readout = rig
    place(scene, scope, (0.0, 0.0), (5.0, 5.0))
    readout.forget_frames(reset_counters=True)
    rng = np.random.default_rng(3)
    before = build_roi(readout.capture(rng, HEALTHY, 2.0, WINDOW))
    failed = (dataclasses.replace(CameraState(), mode=mode), CameraState())
    after = build_roi(readout.capture(rng, failed, 2.0, WINDOW), previous_counters=before.counters)
    assert after.status == (status, "ok")
    assert after.images[0].shape == (144, 176, 3)


def test_noise_estimate_matches_the_simulator(rig: ScopePair) -> None:
    _scene, _scope, readout = rig
    frame = readout.capture(np.random.default_rng(4), (CameraState(), CameraState()), 6.0, WINDOW)[
        0
    ]
    channel = frame[1:, :, 1].astype(np.float32)
    assert frame_noise_dn(channel) == pytest.approx(noise_sigma(channel), abs=1e-9)


def test_a_window_outside_the_sensor_is_refused(rig: ScopePair) -> None:
    _scene, _scope, readout = rig
    with pytest.raises(ValueError, match="is not inside the 512x512 sensor"):
        readout.capture(np.random.default_rng(0), HEALTHY, 2.0, (0, 600, 0, 10))
