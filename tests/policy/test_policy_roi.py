"""The region of interest (medvla_policy.roi): size, pixel size, determinism, fault flags, errors.

These tests build frames by hand (no simulator); tests/sim/test_sim_roi_view.py checks the
crop on rendered frames and the sim's ROI readout.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from medvla_policy.roi import ROI_VERSION, RoiInputError, RoiLayout, build_roi, frame_noise_dn

SENSOR = (512, 512)


def stamped(frame: np.ndarray, counter: int) -> np.ndarray:
    """``frame`` with the sim's frame stamp (sync 255,0,255,0 then 24 bits) in row 0."""
    out = frame.copy()
    out[0, :4] = np.array([255, 0, 255, 0], np.uint8)[:, None]
    for bit in range(24):
        out[0, 4 + bit] = 255 if (counter >> bit) & 1 else 0
    return out


def scene_frames(seed: int = 0, counter: int = 1) -> list[np.ndarray]:
    """Two 512 px frames: grey background, mild noise, a dark bar (needle), stamped."""
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(2):
        f = np.clip(rng.normal(150, 2.0, (512, 512, 3)), 0, 255).astype(np.uint8)
        f[150:220, 240 + 10 * k : 246 + 10 * k] = 40
        frames.append(stamped(f, counter))
    return frames


def test_roi_size_and_pixel_size_at_512_px() -> None:
    roi = build_roi(scene_frames())
    assert roi.pixel_um == pytest.approx(1000 / 512) and roi.pixel_um <= 2.0
    assert [im.shape for im in roi.images] == [(144, 176, 3), (144, 176, 3)]
    assert all(im.dtype == np.uint8 for im in roi.images)
    assert roi.tip_rows == 96
    assert roi.status == ("ok", "ok") and roi.ok
    assert roi.counters == (1, 1)
    assert roi.version == ROI_VERSION


def test_roi_windows_are_fixed_by_the_calibration_and_centred_on_the_nominal_hole() -> None:
    layout = RoiLayout()
    (tip_rows, cols), (hole_rows, hole_cols) = layout.windows(512, 512)
    assert cols == hole_cols  # shared columns: needle minus hole column is the error
    assert (cols.start + cols.stop - 1) / 2 == 255.5  # the nominal hole column, u0
    assert (hole_rows.start + hole_rows.stop - 1) / 2 == 383.5  # the nominal hole row, v0
    assert layout.readout_window(512, 512) == (tip_rows.start - 1, hole_rows.stop, 168, 344)
    # the same field at twice the resolution: twice the pixels
    (t2, c2), (h2, _) = layout.windows(1024, 1024)
    assert (t2.stop - t2.start, h2.stop - h2.start, c2.stop - c2.start) == (192, 96, 352)


def test_a_finer_sensor_gives_a_larger_roi_of_the_same_field() -> None:
    frames = [np.full((1024, 1024, 3), 128, np.uint8)] * 2
    roi = build_roi(frames, sensor_size=(1024, 1024))
    assert roi.images[0].shape == (288, 352, 3)
    assert roi.pixel_um == pytest.approx(1000 / 1024)


def test_a_sensor_coarser_than_2_um_per_pixel_is_refused() -> None:
    frames = [np.zeros((256, 256, 3), np.uint8)] * 2
    with pytest.raises(RoiInputError, match=r"3\.91 µm per pixel; the ROI needs <= 2\.0 µm"):
        build_roi(frames, sensor_size=(256, 256))


def test_same_frames_give_the_same_pixels_and_hash() -> None:
    a, b = build_roi(scene_frames(3)), build_roi(scene_frames(3))
    assert a.sha256 == b.sha256 and len(a.sha256) == 64
    for x, y in zip(a.images, b.images, strict=True):
        np.testing.assert_array_equal(x, y)
    assert build_roi(scene_frames(4)).sha256 != a.sha256


def test_the_hash_covers_the_crop_and_only_the_crop() -> None:
    base = scene_frames(5)
    ref = build_roi(base).sha256
    inside = [f.copy() for f in base]
    inside[1][400, 200] ^= 1  # a pixel in camera 2's hole window
    assert build_roi(inside).sha256 != ref
    outside = [f.copy() for f in base]
    outside[0][20, 20] ^= 1  # far from both windows
    assert build_roi(outside).sha256 == ref


def test_full_frame_and_readout_window_give_the_same_roi() -> None:
    full = scene_frames(6)
    r0, r1, c0, c1 = RoiLayout().readout_window(*SENSOR)
    windows = [f[r0:r1, c0:c1].copy() for f in full]
    for w, f in zip(windows, full, strict=True):
        w[0] = f[0, :176]  # the readout carries its own stamp in its row 0
    a, b = build_roi(full), build_roi(windows)
    assert a.sha256 == b.sha256 and a.counters == b.counters == (1, 1)


def test_build_roi_reads_frames_only() -> None:
    """No state, truth or random source: only frames and fixed calibration parameters."""
    params = set(inspect.signature(build_roi).parameters)
    assert params == {
        "frames",
        "layout",
        "sensor_size",
        "previous_counters",
        "black_max_dn",
        "noise_flag_dn",
    }


def test_a_black_frame_is_flagged_not_raised() -> None:
    frames = scene_frames()
    frames[1] = np.zeros_like(frames[1])
    roi = build_roi(frames)
    assert roi.status == ("ok", "black") and not roi.ok
    assert roi.counters == (1, None)
    assert roi.images[1].shape == (144, 176, 3) and int(roi.images[1].max()) == 0


def test_a_frozen_frame_is_flagged_from_the_previous_counters() -> None:
    first = build_roi(scene_frames(counter=7))
    assert first.status == ("ok", "ok")
    again = build_roi(scene_frames(counter=7), previous_counters=first.counters)
    assert again.status == ("frozen", "frozen")
    nxt = build_roi(scene_frames(counter=8), previous_counters=first.counters)
    assert nxt.status == ("ok", "ok")


def test_a_noisy_frame_is_flagged() -> None:
    frames = scene_frames()
    rng = np.random.default_rng(1)
    noisy = np.clip(frames[0].astype(float) + rng.normal(0, 40, frames[0].shape), 0, 255)
    frames[0] = stamped(noisy.astype(np.uint8), 1)
    assert build_roi(frames).status == ("noisy", "ok")


def test_a_frame_without_stamp_is_flagged() -> None:
    frames = scene_frames()
    frames[0][0, :28] = 128
    assert build_roi(frames).status == ("no-stamp", "ok")


@pytest.mark.parametrize(
    ("frame", "message"),
    [
        (np.zeros((512, 512), np.uint8), r"frame 0 has shape \(512, 512\); expected H×W×3"),
        (np.zeros((512, 512, 4), np.uint8), r"expected H×W×3"),
        (np.full((512, 512, 3), np.nan), r"frame 0 holds NaN or infinite values"),
        (np.zeros((512, 512, 3), np.float32), r"dtype float32; expected uint8"),
        (np.zeros((300, 300, 3), np.uint8), r"expected the 512x512 sensor frame"),
    ],
)
def test_malformed_frames_raise_a_clear_error(frame: np.ndarray, message: str) -> None:
    with pytest.raises(RoiInputError, match=message):
        build_roi([frame, frame])


def test_not_two_frames_raise_a_clear_error() -> None:
    with pytest.raises(RoiInputError, match="expected 2 frames"):
        build_roi(scene_frames()[:1])


def test_a_layout_that_does_not_fit_the_frame_is_refused() -> None:
    with pytest.raises(RoiInputError, match="do not fit a 512x300 frame"):
        RoiLayout().readout_window(512, 300)


def test_noise_estimate_reads_white_noise() -> None:
    rng = np.random.default_rng(2)
    img = (100 + rng.normal(0, 5.0, (200, 200))).astype(np.float32)
    assert frame_noise_dn(img) == pytest.approx(5.0, rel=0.1)


def test_to_pil_gives_rgb_images_of_the_crop_size() -> None:
    images = build_roi(scene_frames()).to_pil()
    assert [(im.mode, im.size) for im in images] == [("RGB", (176, 144))] * 2


def test_the_serving_reader_tells_a_frozen_camera_from_a_restarted_stream() -> None:
    from medvla_policy.roi import RoiReader

    reader = RoiReader()
    reader.read(scene_frames(counter=7))
    assert reader.status == ("ok", "ok")
    reader.read(scene_frames(counter=7))  # the same frame again: frozen
    assert reader.status == ("frozen", "frozen")
    reader.read(scene_frames(counter=3))  # the counter went back: a restarted camera
    assert reader.status == ("ok", "ok")
    reader.read(scene_frames(counter=4))
    assert reader.status == ("ok", "ok")
    cut = reader.read(scene_frames(counter=5))[:2]
    reader.read(list(cut))  # images already cut (a dataset row): no flags to give
    assert reader.status is None


def test_a_new_episode_starts_a_new_counter_stream() -> None:
    from medvla_policy.roi import RoiReader
    from medvla_safety.runtime.loop import ProposerInput

    def shown(counter: int, cycle: int) -> ProposerInput:
        views = (np.zeros((8, 8, 3), np.uint8),) * 2
        return ProposerInput(observation_id=cycle, images=(*views, *scene_frames(counter=counter)),
                             instruction="", state={}, allowed=frozenset(), functions=(),
                             spec_id="x")  # fmt: skip

    reader = RoiReader()
    reader.attach(shown(5, 0), {})
    reader.attach(shown(5, 1), {})
    assert reader.status == ("frozen", "frozen")
    reader.attach(shown(5, 0), {})  # cycle 0 of the next episode: the same counter is no freeze
    assert reader.status == ("ok", "ok")
