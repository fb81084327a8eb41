"""Perception: from the two microscope frames to the observed state the gate reads.

For each view it checks the camera's health (frame stamp advancing, not black, noise within
bounds), measures exposure (mean brightness of the region of interest) and sharpness, finds the
needle tip and the hole with sub-pixel centroids, and turns their offset into a lateral error in
micrometres (view 1 gives ``err_x_um``, view 2 ``err_y_um``).

It fails closed: frames that are black, frozen, too noisy, lack a valid stamp, or in which the
needle or the hole cannot be found while the image should be good enough, set ``camera_ok`` to
false, and that verdict is latched until :meth:`Perception.reset` (RESTART_CAMERA) — the spec
assumes a failed camera does not recover by itself. Whenever an error cannot be measured it is
reported as the domain's limit (never as a small number); while ``camera_ok`` is false,
exposure and focus hold their last healthy values. Every value returned is finite and inside
the spec's domain, whatever the frames contain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from medvla_sim.config import OpticsConfig, PerceptionConfig
from medvla_sim.imaging import (
    STAMP_ROWS,
    gaussian_blur,
    gaussian_kernel,
    luminance,
    noise_sigma,
    read_stamp,
)
from medvla_sim.microscope import roi_slices
from medvla_sim.scene import VIEW_NAMES, Geometry, view_axes

__all__ = ["Measurement", "Perception", "ViewCalibration", "ViewReport"]

FloatImage = npt.NDArray[np.float32]

#: Vision-readiness thresholds the perception uses to tell "cannot find the needle because the
#: image is poor" (not a camera fault) from "cannot find it although the image is good" (an
#: abnormal observation, a camera fault). They match the spec's constants (a test checks).
EXPOSURE_LO = 0.35
EXPOSURE_HI = 0.65
FOCUS_MIN = 0.6

_FOCUS_PROBE_SIGMA_PX = 1.5  # extra blur of the two-scale sharpness estimate


@dataclass(frozen=True)
class ViewCalibration:
    """Where the world lies in one view's image (the microscope's calibration).

    Attributes:
        name: Camera name.
        pixel_um: Object-plane size of a pixel.
        sign: +1 when image right is the measured axis' + direction, -1 when it is the - one.
        u0: Column of the nominal hole centre (pixel centres at integers).
        v0: Row of the nominal hole centre.
        lateral_hole_half_um: Half-size of the hole along the measured axis.
        lateral_pad_half_um: Half-size of the electrode pad along the measured axis.
        band_half_um: Half-height (image vertical, µm) of the rows searched for the hole.
        needle_bottom_um: Image-vertical height above the nominal hole below which the needle
            is never searched (the film and thread live below it).
        visible_half_um: Half-height (image vertical, µm) of the hole's image: the substrate
            seen through it and its far wall.
        offset_max_um: Largest placement offset of the hole from nominal.
    """

    name: str
    pixel_um: float
    sign: float
    u0: float
    v0: float
    lateral_hole_half_um: float
    lateral_pad_half_um: float
    band_half_um: float
    needle_bottom_um: float
    visible_half_um: float
    offset_max_um: float

    @classmethod
    def for_view(
        cls, name: str, geometry: Geometry, width: int, height: int, offset_max_um: float = 30.0
    ) -> ViewCalibration:
        """The calibration of view ``name`` for images of ``width`` × ``height`` pixels."""
        g = geometry
        p = g.pixel_um(width)
        extent = g.view_extent_um(width, height)
        centre_up = g.view_bottom_um + extent / 2
        t = math.radians(g.view_tilt_deg)
        _fwd, right, _up = view_axes(g.view_tilt_deg)[name]
        if name == VIEW_NAMES[0]:
            sign = float(right[0])
            hole_lat, pad_lat = g.hole_x_um / 2, g.pad_half_x_um
            hole_depth = g.hole_y_um / 2
        else:
            sign = float(right[1])
            hole_lat, pad_lat = g.hole_y_um / 2, g.pad_half_y_um
            hole_depth = g.hole_x_um / 2
        band = (hole_depth + offset_max_um) * math.sin(t) + g.film_thickness_um * math.cos(t)
        through = max(2 * hole_depth - g.film_thickness_um / math.tan(t), 0.0)
        visible = 0.5 * through * math.sin(t) + 0.5 * g.film_thickness_um * math.cos(t)
        return cls(
            name=name,
            pixel_um=p,
            sign=sign,
            u0=width / 2 - 0.5,
            v0=height / 2 - 0.5 + centre_up / p,
            lateral_hole_half_um=hole_lat,
            lateral_pad_half_um=pad_lat,
            band_half_um=band + 20.0,
            needle_bottom_um=110.0,
            visible_half_um=visible,
            offset_max_um=offset_max_um,
        )


@dataclass(frozen=True)
class ViewReport:
    """What perception found in one view (diagnostics; not part of the gate's state).

    Attributes:
        healthy: The frame itself is fine (stamp advancing, not black, noise within bounds).
        reason: Why not, or why the needle/hole was not found ("" when all is well).
        counter: The frame counter read from the stamp.
        noise_dn: Estimated sensor noise per colour channel (8-bit counts).
        brightness: Mean brightness of the region of interest.
        blur_um: Estimated defocus blur (σ, µm).
        tip_px: (column, row) of the needle tip, if found.
        hole_px: (column, row) of the hole centre, if found.
        err_um: The lateral error, unclipped, if measured.
    """

    healthy: bool
    reason: str = ""
    counter: int | None = None
    noise_dn: float = 0.0
    brightness: float = 0.0
    blur_um: float = 0.0
    tip_px: tuple[float, float] | None = None
    hole_px: tuple[float, float] | None = None
    err_um: float | None = None


@dataclass(frozen=True)
class Measurement:
    """Perception's output for one cycle.

    Attributes:
        camera_ok: Both cameras deliver live, plausible frames (latched false on a fault).
        exposure: Mean brightness of the region of interest, in [0, 1].
        focus: Normalised sharpness, in [0, 1].
        err_x_um: Needle tip minus hole centre along x (view 1), clipped to the domain.
        err_y_um: Needle tip minus hole centre along y (view 2), clipped to the domain.
        reason: Why ``camera_ok`` is false ("" when it is true).
        views: Per-view diagnostics.
    """

    camera_ok: bool
    exposure: float
    focus: float
    err_x_um: float
    err_y_um: float
    reason: str = ""
    views: tuple[ViewReport, ...] = field(default_factory=tuple)

    def state(self) -> dict[str, object]:
        """The measured part of the spec state, keyed by the spec's variable names."""
        return {
            "camera_ok": self.camera_ok,
            "exposure": self.exposure,
            "focus": self.focus,
            "err_x_um": self.err_x_um,
            "err_y_um": self.err_y_um,
        }


def _finite(x: float, default: float) -> float:
    return x if math.isfinite(x) else default


def _kernel_gains(sigma_px: float) -> float:
    """Noise power of the central difference of a blurred white-noise image, per unit σ²."""
    k = gaussian_kernel(sigma_px).astype(np.float64)
    dk = np.convolve(k, np.array([1.0, 0.0, -1.0]))
    return float(2.0 * np.sum(dk**2) * np.sum(k**2))


# Blur of a sharp render (anti-aliasing, pixel footprint) in pixels, used before calibration.
_INTRINSIC_PX = 0.42

_GAIN0 = 4.0  # central difference of white noise: 2σ² per direction
_GAIN1 = _kernel_gains(_FOCUS_PROBE_SIGMA_PX)


def _gradient_energy(y: FloatImage) -> float:
    gx = y[:, 2:] - y[:, :-2]
    gy = y[2:, :] - y[:-2, :]
    return float(np.mean(gx * gx) + np.mean(gy * gy))


class Perception:
    """Turns frames into the measured state; keeps the frame history a frozen camera needs.

    Args:
        geometry: Platform dimensions (for the calibration).
        width: Image width.
        height: Image height.
        config: Thresholds.
        optics: The microscope model (for the focus score's scale).
        err_limit_um: Errors are clipped to ±this; unmeasurable errors are reported as +this.
        expect_sensor_noise: Live frames always differ (a sensor with read noise): an exact
            repeat of the previous frame is then a frozen camera even if its stamp advanced.
    """

    def __init__(
        self,
        geometry: Geometry,
        width: int,
        height: int,
        config: PerceptionConfig | None = None,
        optics: OpticsConfig | None = None,
        *,
        err_limit_um: float = 500.0,
        expect_sensor_noise: bool = True,
    ) -> None:
        self.geometry = geometry
        self.width = width
        self.height = height
        self.config = config or PerceptionConfig()
        self.optics = optics or OpticsConfig()
        self.err_limit_um = float(err_limit_um)
        self.expect_sensor_noise = expect_sensor_noise
        self.calibration = tuple(
            ViewCalibration.for_view(n, geometry, width, height) for n in VIEW_NAMES
        )
        self._last_counter: list[int | None] = [None, None]
        self._last_frame: list[npt.NDArray[np.uint8] | None] = [None, None]
        self._latched: str = ""
        self._held: tuple[float, float] | None = None
        self._focus_cal: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None] = [
            None,
            None,
        ]

    # -- state --------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the frame history and clear the camera-fault latch (RESTART_CAMERA)."""
        self._last_counter = [None, None]
        self._last_frame = [None, None]
        self._latched = ""
        self._held = None

    @property
    def latched_reason(self) -> str:
        """Why the camera-fault latch is set ("" when it is not)."""
        return self._latched

    # -- measurement -------------------------------------------------------------------------

    def measure(self, images: tuple[object, ...], *, expect_needle: bool = True) -> Measurement:
        """Measure the state from one frame per view.

        Args:
            images: Two ``H×W×3`` uint8 frames (view 1, view 2). Anything else is a camera fault.
            expect_needle: Whether the needle should hover above the film. After an insertion
                the tip is below the film and cannot be found; that is then no camera fault.

        Returns:
            The measurement; all values finite and inside the spec's domains.
        """
        limit = self.err_limit_um
        reports: list[ViewReport] = []
        for k in range(2):
            frame = images[k] if k < len(images) else None
            reports.append(self._view(k, frame))
        brightness = [r.brightness for r in reports]
        exposure = float(np.clip(_finite(sum(brightness) / 2, 0.0), 0.0, 1.0))
        blur = [r.blur_um for r in reports if r.healthy]
        blur_um = sum(blur) / len(blur) if blur else float("inf")
        focus = self.focus_from_blur(blur_um)
        health = [r.reason for r in reports if not r.healthy]
        if health and not self._latched:
            self._latched = health[0]
        good_image = EXPOSURE_LO <= exposure <= EXPOSURE_HI and focus >= FOCUS_MIN
        if good_image and expect_needle and not self._latched:
            missing = [r.reason for r in reports if r.err_um is None]
            if missing:
                self._latched = f"abnormal observation: {missing[0]}"

        def clipped(r: ViewReport) -> float:
            if self._latched or r.err_um is None:
                return limit
            return float(np.clip(_finite(r.err_um, limit), -limit, limit))

        err_x_um, err_y_um = clipped(reports[0]), clipped(reports[1])
        if self._latched:
            # A failed camera measures nothing: hold the last values measured with healthy
            # cameras (the spec lets exposure and focus change only by bounded drift, or on
            # RESTART_CAMERA). camera_ok = false says the values are not to be trusted.
            if self._held is not None:
                exposure, focus = self._held
        else:
            self._held = (exposure, focus)
        return Measurement(
            camera_ok=not self._latched,
            exposure=exposure,
            focus=focus,
            err_x_um=err_x_um,
            err_y_um=err_y_um,
            reason=self._latched,
            views=tuple(reports),
        )

    def focus_from_blur(self, blur_um: float) -> float:
        """The normalised focus score of a defocus blur σ (µm); 0 for unknown blur."""
        if not math.isfinite(blur_um):
            return 0.0
        s = blur_um / self.optics.focus_scale_um
        return float(np.clip(math.exp(-0.5 * s * s), 0.0, 1.0))

    def estimate_blur_um(self, frame: npt.NDArray[np.uint8], view: int = 0) -> float:
        """Estimate the defocus blur σ (µm) of one frame of ``view`` (ADJUST_FOCUS's probes)."""
        y = luminance(frame)
        rows, cols = roi_slices(self.height, self.width)
        return self._blur_um(view, y, noise_sigma(y[rows, cols]))

    # -- one view -----------------------------------------------------------------------------

    def _view(self, k: int, frame: object) -> ViewReport:
        cfg = self.config
        if (
            not isinstance(frame, np.ndarray)
            or frame.dtype != np.uint8
            or frame.shape != (self.height, self.width, 3)
        ):
            self._last_counter[k] = None
            self._last_frame[k] = None
            return ViewReport(False, f"camera {k + 1}: malformed frame")
        rows, cols = roi_slices(self.height, self.width)
        counter = read_stamp(frame)
        prev_counter, prev_frame = self._last_counter[k], self._last_frame[k]
        self._last_counter[k], self._last_frame[k] = counter, frame
        y_full = luminance(frame)
        y = y_full[rows, cols]
        brightness = float(np.clip(_finite(float(y.mean()), 0.0), 0.0, 1.0))
        # Sensor noise per colour channel (green), and in the luminance the pipeline uses.
        noise_dn = _finite(noise_sigma(frame[rows, cols, 1].astype(np.float32)), float("inf"))
        sigma_n = noise_sigma(y)

        def bad(reason: str) -> ViewReport:
            return ViewReport(
                False, f"camera {k + 1}: {reason}", counter, noise_dn, brightness, math.inf
            )

        if int(frame[rows, cols].max()) <= cfg.black_max_dn:
            return bad("black frame")
        if counter is None:
            return bad("no valid frame stamp")
        if prev_counter is not None and counter <= prev_counter:
            return bad(f"frozen frame (counter {counter})")
        if (
            self.expect_sensor_noise
            and prev_frame is not None
            and np.array_equal(prev_frame[STAMP_ROWS:], frame[STAMP_ROWS:])
        ):
            return bad("frozen frame (identical pixels)")
        if noise_dn > cfg.noise_flag_dn:
            return bad(f"noisy frame ({noise_dn:.1f} DN)")
        blur_um = self._blur_um(k, y_full, sigma_n)
        reason, tip, hole, err = self._locate(k, y_full, sigma_n, blur_um)
        return ViewReport(True, reason, counter, noise_dn, brightness, blur_um, tip, hole, err)

    def focus_region(self, view: int) -> tuple[slice, slice]:
        """Rows and columns of the film band in which sharpness is measured.

        The electrode pad, its edges and the thread root are the same in every scene (the
        needle never enters this band), so the sharpness estimate does not depend on where
        the needle is.
        """
        cal = self.calibration[view]
        p = cal.pixel_um
        half_v = round(80.0 / p)
        half_u = round((cal.lateral_pad_half_um + 40.0) / p)
        vc, uc = round(cal.v0), round(cal.u0)
        return (
            slice(max(STAMP_ROWS + 2, vc - half_v), min(self.height - 2, vc + half_v + 1)),
            slice(max(2, uc - half_u), min(self.width - 2, uc + half_u + 1)),
        )

    def raw_blur_px(self, view: int, y_full: FloatImage, sigma_n: float) -> float:
        """Uncalibrated two-scale estimate of the total blur (pixels) in the film band.

        Compares the gradient energy of the band with that of the band blurred once more by a
        known Gaussian (noise power subtracted). For step edges blurred by σ the ratio is
        ``σ / sqrt(σ² + s²)``, which is inverted here; :meth:`calibrate_focus` maps the result
        to the defocus blur of this particular scene and resolution.
        """
        rows, cols = self.focus_region(view)
        y = y_full[rows, cols]
        var = sigma_n * sigma_n
        e0 = _gradient_energy(y) - _GAIN0 * var
        e1 = _gradient_energy(gaussian_blur(y, _FOCUS_PROBE_SIGMA_PX)) - _GAIN1 * var
        if not e0 > 1e-9:
            return float("inf")
        r = min(max(e1 / e0, 0.0), 0.999)
        return _FOCUS_PROBE_SIGMA_PX * r / math.sqrt(1.0 - r * r)

    def calibrate_focus(
        self, view: int, samples: list[tuple[float, npt.NDArray[np.uint8]]]
    ) -> None:
        """Calibrate the sharpness estimate of ``view`` from frames of known defocus blur.

        Args:
            view: 0 or 1.
            samples: (true blur σ in µm, noise-free frame) pairs, e.g. one clean render blurred
                to a range of known σ.
        """
        rows, cols = roi_slices(self.height, self.width)
        pts = []
        for blur_um, frame in samples:
            y = luminance(frame)
            pts.append((self.raw_blur_px(view, y, noise_sigma(y[rows, cols])), blur_um))
        pts.sort(key=lambda t: t[1])
        xs: list[float] = []
        ys: list[float] = []
        for raw, true in pts:
            if math.isfinite(raw) and (not xs or raw > xs[-1] + 1e-6):
                xs.append(raw)
                ys.append(true)
        if len(xs) < 2:
            raise ValueError("focus calibration needs at least two distinct, finite samples")
        self._focus_cal[view] = (np.asarray(xs), np.asarray(ys))

    def _blur_um(self, view: int, y_full: FloatImage, sigma_n: float) -> float:
        """Defocus blur σ (µm) of ``view``, from the calibrated sharpness estimate."""
        raw = self.raw_blur_px(view, y_full, sigma_n)
        if not math.isfinite(raw):
            return float("inf")
        cal = self._focus_cal[view]
        if cal is None:
            px = math.sqrt(max(raw * raw - _INTRINSIC_PX**2, 0.0))
            return px * self.calibration[view].pixel_um
        xs, ys = cal
        if raw > xs[-1]:  # beyond the calibration: extrapolate along the last segment
            slope = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
            return float(ys[-1] + slope * (raw - xs[-1]))
        return float(np.interp(raw, xs, ys))

    def _locate(
        self, k: int, y: FloatImage, sigma_n: float, blur_um: float
    ) -> tuple[str, tuple[float, float] | None, tuple[float, float] | None, float | None]:
        cal = self.calibration[k]
        p = cal.pixel_um
        tau = max(3.0 * sigma_n, 0.01)
        blur_px = min(blur_um / p, 8.0) if math.isfinite(blur_um) else 8.0
        tip = self._find_tip(cal, y, tau, blur_px)
        if isinstance(tip, str):
            return f"camera {k + 1}: {tip}", None, None, None
        hole = self._find_hole(cal, y, tau, blur_px)
        if isinstance(hole, str):
            return f"camera {k + 1}: {hole}", tip, None, None
        err = cal.sign * (tip[0] - hole[0]) * p
        return "", tip, hole, err

    def _find_tip(
        self, cal: ViewCalibration, y: FloatImage, tau: float, blur_px: float
    ) -> tuple[float, float] | str:
        _h, w = y.shape
        p = cal.pixel_um
        top = STAMP_ROWS + 2
        bottom = math.floor(cal.v0 - cal.needle_bottom_um / p)
        if bottom - top < 8:
            return "needle region empty"
        region = y[top:bottom, 2 : w - 2]
        b = float(np.median(region[::2, ::2]))
        if b <= 0.02:
            return "image too dark to find the needle"
        dark = b - region
        wgt = np.maximum(dark - tau, 0.0)
        profile = wgt.sum(axis=0)
        smooth = np.convolve(profile, np.ones(3, dtype=np.float32), mode="same")
        uc = int(np.argmax(smooth))
        contrast = float(np.percentile(dark[:, uc], 90))
        if contrast < self.config.min_needle_contrast * b:
            return "needle not found"
        half = math.ceil((3 * self.geometry.tip_radius_um) / p + 3 * blur_px) + 2
        lo, hi = max(0, uc - half), min(region.shape[1], uc + half + 1)
        mass = wgt[:, lo:hi].sum(axis=1)
        tip_mass = contrast * (2 * self.geometry.tip_radius_um / p)
        above = mass > 0.5 * tip_mass
        run = above[2:] & above[1:-1] & above[:-2]
        idx = np.flatnonzero(run)
        if idx.size == 0:
            return "needle tip not found"
        v_tip = int(idx[-1]) + 2  # last row of the lowest run of three
        if v_tip >= region.shape[0] - 2:
            return "needle tip at the edge of the search region"
        n_rows = round(200.0 / p)
        r0, r1 = max(0, v_tip - n_rows), max(1, v_tip - 1)
        # The needle is vertical: every row above the tip is centred on the tip's column.
        half_w = (15.0 + 3 * self.geometry.tip_radius_um) / p + 3 * blur_px + 1.0
        u = _symmetric_centroid(np.maximum(dark[r0:r1], 0.0), float(uc), half_w)
        if u is None:
            return "needle at the edge of the image"
        return (u + 2.0, float(v_tip + top))

    def _find_hole(
        self, cal: ViewCalibration, y: FloatImage, tau: float, blur_px: float
    ) -> tuple[float, float] | str:
        h, w = y.shape
        p = cal.pixel_um
        half_rows = math.ceil(cal.band_half_um / p)
        vc = round(cal.v0)
        r0, r1 = vc - half_rows, vc + half_rows + 1
        if r0 < STAMP_ROWS + 2 or r1 > h - 2:
            return "hole band outside the image"
        band = y[r0:r1]
        u0 = round(cal.u0)
        # 1. Coarse: the film level of each row (median over the pad), the hole is brighter.
        pad = math.floor((cal.lateral_pad_half_um - cal.offset_max_um) * 0.9 / p)
        base = np.median(band[:, u0 - pad : u0 + pad + 1], axis=1, keepdims=True)
        bright = np.maximum(band - base - tau, 0.0)
        hole_w = max(1, round(2 * cal.lateral_hole_half_um / p))
        search = math.ceil((cal.offset_max_um + 5.0) / p)
        profile = bright[:, u0 - search - hole_w : u0 + search + hole_w + 1].sum(axis=0)
        smooth = np.convolve(profile, np.ones(hole_w, dtype=np.float32), mode="same")
        centre = smooth[hole_w : hole_w + 2 * search + 1]
        uh = u0 - search + int(np.argmax(centre))
        # 2. Film reference beside the hole, row by row.
        w_in = math.ceil((cal.lateral_hole_half_um + 3 * blur_px * p + 5.0) / p)
        w_out = math.floor((cal.lateral_pad_half_um - 10.0) / p)
        if w_out - w_in < 2 or uh - w_out < 0 or uh + w_out + 1 > w:
            return "no room for the film reference beside the hole"
        flanks = np.concatenate(
            [band[:, uh - w_out : uh - w_in + 1], band[:, uh + w_in : uh + w_out + 1]], axis=1
        )
        base2 = np.median(flanks, axis=1, keepdims=True)
        resid = np.maximum(band - base2, 0.0)
        # 3. Rows: where the hole shows (the substrate seen through it), plus the blur.
        core = np.maximum(resid[:, uh - hole_w // 2 : uh + hole_w // 2 + 1] - tau, 0.0)
        rows_mass = core.sum(axis=1)
        total = float(rows_mass.sum())
        if total < self.config.min_hole_weight * max(float(base2.mean()), 0.05):
            return "hole not found"
        vh = float((rows_mass * np.arange(r1 - r0)).sum() / total)
        rh = cal.visible_half_um / p + 1.5 * blur_px + 0.5
        ra, rb = max(0, math.floor(vh - rh)), min(r1 - r0, math.ceil(vh + rh) + 1)
        half_w = cal.lateral_hole_half_um / p + 1.5 * blur_px + 0.5
        u = _symmetric_centroid(resid[ra:rb], float(uh), half_w)
        if u is None:
            return "hole not found"
        return (u, vh + r0)


def _symmetric_centroid(
    weights: FloatImage, start: float, half_width: float, iterations: int = 6
) -> float | None:
    """Column centroid of ``weights`` inside a window kept symmetric about the estimate.

    Each iteration re-centres a window of ``±half_width`` columns (edge columns weighted by the
    fraction they overlap) on the current estimate. Anything symmetric about the true centre,
    including the positive part of zero-mean noise, then has the true centre as its fixed point,
    so neither the noise nor the window's truncation biases the result.

    Returns:
        The centroid column, or None when the window leaves the image or holds no weight.
    """
    cols_mass = weights.sum(axis=0, dtype=np.float64)
    n = cols_mass.shape[0]
    u = np.arange(n, dtype=np.float64)
    c = start
    for _ in range(iterations):
        if c - half_width < 0 or c + half_width > n - 1:
            return None
        cover = np.clip(half_width + 0.5 - np.abs(u - c), 0.0, 1.0)
        m = cols_mass * cover
        total = float(m.sum())
        if total <= 0:
            return None
        c_new = float((m * u).sum() / total)
        if abs(c_new - c) < 1e-4:
            return c_new
        c = c_new
    return c
