"""Perception: in-domain values whatever the frames, fail-closed health checks, accuracy."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import medvla_sim as sim
from medvla_sim.imaging import gaussian_blur, noise_sigma, read_stamp, write_stamp
from medvla_sim.perception import Perception

H = W = 128
LIMIT = 500.0


def _in_domain(m: sim.Measurement) -> None:
    assert isinstance(m.camera_ok, bool)
    for v in (m.exposure, m.focus):
        assert isinstance(v, float) and math.isfinite(v) and 0.0 <= v <= 1.0
    for v in (m.err_x_um, m.err_y_um):
        assert isinstance(v, float) and math.isfinite(v) and -LIMIT <= v <= LIMIT
    if not m.camera_ok:
        assert m.err_x_um == LIMIT and m.err_y_um == LIMIT  # never a small error
        assert m.reason


@dataclass
class Views:
    clean: list[tuple[np.ndarray, np.ndarray]]
    truth: list[tuple[float, float]]
    plant: sim.ImplantationPlant


@pytest.fixture(scope="module")
def views() -> Iterator[Views]:
    p = sim.ImplantationPlant(sim.EpisodeConfig(width=W, height=H))
    p.reset(seed=0)
    rng = np.random.default_rng(0)
    clean, truth = [], []
    rig = p.rig
    for _ in range(4):
        rig.scene.set_hole_offset(*rng.uniform(-20, 20, size=2))
        rig.scene.teleport((*rng.uniform(-300, 300, size=2), rig.config.geometry.hover_height_um))
        rig.microscope.set_led(0.5)
        rig.changed()
        clean.append(rig.microscope.render_clean())
        truth.append(rig.true_errors_um())
    yield Views(clean, truth, p)
    p.close()


def _fresh(views: Views) -> Perception:
    per = views.plant.rig.perception
    per.reset()
    return per


frames = hnp.arrays(np.uint8, (H, W, 3), elements=st.integers(0, 255))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(a=frames, b=frames)
def test_arbitrary_frames_give_in_domain_values(views: Views, a: np.ndarray, b: np.ndarray) -> None:
    m = _fresh(views).measure((a, b))
    _in_domain(m)
    assert m.camera_ok is False  # no valid frame stamp


@settings(max_examples=15, deadline=None)
@given(
    value=st.integers(0, 255),
    junk=st.sampled_from(
        [
            None,
            "frame",
            3.0,
            np.zeros((H, W), np.uint8),
            np.zeros((H, W, 3), np.float32),
            np.zeros((H + 1, W, 3), np.uint8),
            np.full((H, W, 3), np.nan),
        ]
    ),
)
def test_malformed_and_constant_frames(views: Views, value: int, junk: object) -> None:
    const = np.full((H, W, 3), value, np.uint8)
    write_stamp(const, 1)
    _in_domain(_fresh(views).measure((const, junk)))
    _in_domain(_fresh(views).measure((junk, junk)))
    _in_domain(_fresh(views).measure(()))


@settings(max_examples=30, deadline=None)
@given(
    scene=st.integers(0, 3),
    gain=st.floats(0.2, 1.8),
    defocus=st.floats(-250.0, 250.0),
    noise=st.floats(0.0, 40.0),
    seed=st.integers(0, 2**16),
)
def test_corrupted_real_frames_fail_closed(
    views: Views, scene: int, gain: float, defocus: float, noise: float, seed: int
) -> None:
    """Exposure changes, blur and noise: in domain, and when ready, close to the truth."""
    rng = np.random.default_rng(seed)
    scope = views.plant.rig.microscope
    out = []
    for k in range(2):
        img = np.clip(views.clean[scene][k].astype(np.float32) * gain, 0, 255).astype(np.uint8)
        frame = scope.expose(img, defocus, noise, rng)
        write_stamp(frame, 7)
        out.append(frame)
    m = _fresh(views).measure((out[0], out[1]))
    _in_domain(m)
    ready = m.camera_ok and 0.35 <= m.exposure <= 0.65 and m.focus >= 0.6
    if ready:  # a coarse 128-px plant: a looser bound than the default 256-px one
        tx, ty = views.truth[scene]
        assert abs(m.err_x_um - tx) <= 4.0 and abs(m.err_y_um - ty) <= 4.0


def test_black_and_frozen_and_noisy_frames_are_flagged(views: Views) -> None:
    per = _fresh(views)
    rng = np.random.default_rng(1)
    scope = views.plant.rig.microscope
    good = [scope.expose(views.clean[0][k], 0.0, 2.0, rng) for k in range(2)]
    for k in range(2):
        write_stamp(good[k], 1)
    assert per.measure((good[0], good[1])).camera_ok
    assert not per.measure((good[0], good[1])).camera_ok  # same stamp again: frozen
    assert "frozen" in per.latched_reason
    per.reset()
    black = np.zeros((H, W, 3), np.uint8)
    assert "black" in per.measure((good[0], black)).reason
    per.reset()
    noisy = scope.expose(views.clean[0][1], 0.0, 25.0, rng)
    write_stamp(noisy, 2)
    assert "noisy" in per.measure((good[0], noisy)).reason


def test_identical_pixels_with_an_advancing_stamp_are_frozen(views: Views) -> None:
    per = _fresh(views)
    rng = np.random.default_rng(2)
    scope = views.plant.rig.microscope
    f = [scope.expose(views.clean[1][k], 0.0, 2.0, rng) for k in range(2)]
    for k in range(2):
        write_stamp(f[k], 5)
    first = per.measure((f[0], f[1]))
    assert (first.camera_ok, first.reason) == (True, "")
    g = [x.copy() for x in f]
    for k in range(2):
        write_stamp(g[k], 6)
    frozen = per.measure((g[0], g[1]))
    assert frozen.camera_ok is False
    assert "frozen frame (identical pixels)" in frozen.reason


def test_exposure_and_focus_track_the_truth(views: Views) -> None:
    rig = views.plant.rig
    per = rig.perception
    rng = np.random.default_rng(3)
    last = 2.0
    for defocus in (0.0, 60.0, 100.0, 140.0, 200.0):
        per.reset()
        frames = [rig.microscope.expose(views.clean[2][k], defocus, 2.0, rng) for k in range(2)]
        for k in range(2):
            write_stamp(frames[k], 1)
        m = per.measure((frames[0], frames[1]))
        assert abs(m.focus - rig.microscope.focus_score(defocus)) <= 0.15
        assert m.focus <= last + 0.02
        last = m.focus


def test_held_values_while_failed(small_plant: sim.ImplantationPlant) -> None:
    from dataclasses import replace

    cfg = replace(
        small_plant.config,
        faults=sim.FaultSchedule((sim.Fault.camera_failure(1, mode=sim.CameraMode.BLACK),)),
    )
    obs = small_plant.reset(seed=4, config=cfg)
    small_plant.execute("ADJUST_FOCUS")
    failed = small_plant.observe()
    assert failed.measured["camera_ok"] is False
    # a dead camera measures nothing: exposure and focus hold (the spec's drift bounds hold)
    small_plant.reset(seed=4, config=replace(cfg, faults=sim.FaultSchedule()))
    assert abs(float(failed.measured["exposure"]) - float(obs.measured["exposure"])) <= 0.05  # type: ignore[arg-type]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**24 - 1))
def test_stamp_round_trip(counter: int) -> None:
    img = np.random.default_rng(counter).integers(0, 256, (8, 40, 3), dtype=np.uint8)
    write_stamp(img, counter)
    assert read_stamp(img) == counter


@settings(max_examples=20, deadline=None)
@given(sigma=st.floats(0.5, 30.0), seed=st.integers(0, 1000))
def test_noise_estimate(sigma: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    img = np.clip(120 + rng.normal(0, sigma, (120, 120)), 0, 255).astype(np.float32)
    assert noise_sigma(img) == pytest.approx(sigma, rel=0.12, abs=0.3)


@settings(max_examples=20, deadline=None)
@given(sigma=st.floats(0.0, 6.0), seed=st.integers(0, 1000))
def test_blur_keeps_the_mean(sigma: float, seed: int) -> None:
    img = np.random.default_rng(seed).random((40, 50, 3)).astype(np.float32)
    out = gaussian_blur(img, sigma)
    assert out.shape == img.shape and out.dtype == np.float32
    assert float(out.mean()) == pytest.approx(float(img.mean()), abs=0.02)
