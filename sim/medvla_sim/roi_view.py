"""A region-of-interest readout of the microscopes at a finer pixel (issue 25).

A real rig reads fine detail either through a second magnification aimed at the nominal site
or through a region-of-interest readout of a high-resolution sensor. :class:`RoiReadout`
simulates the second: the same two cameras, the same LED, focus axis and optics, rendered at
``width`` pixels across the same field (512 px: 1.95 µm per pixel), of which only a fixed
sensor window is exposed and delivered (with its own frame stamp in row 0 and the cameras'
faults: black, frozen or noisy, as :meth:`medvla_sim.microscope.Microscope.capture`).

It is additive: the plant's own microscope, frames and random streams are untouched (it only
raises the scene model's offscreen buffer size, which existing renderers do not read again),
so existing episodes render the same. The window comes from the caller (``medvla_policy.roi``'s
layout computes it from the calibration), so ``sim`` does not depend on ``policy``.

Example:
    >>> import numpy as np
    >>> from medvla_sim.config import OpticsConfig
    >>> from medvla_sim.microscope import CameraState, Microscope
    >>> from medvla_sim.scene import Geometry, Scene
    >>> scene = Scene(Geometry(), 128, 128)
    >>> with RoiReadout(Microscope(scene, 128, 128, OpticsConfig()), 512) as roi:
    ...     frames = roi.capture(np.random.default_rng(0), (CameraState(), CameraState()),
    ...                          2.0, (135, 408, 168, 344))
    >>> frames[0].shape
    (273, 176, 3)
"""

from __future__ import annotations

from types import TracebackType

import numpy as np

from medvla_sim.imaging import gaussian_kernel
from medvla_sim.microscope import CameraBuffers, CameraState, Frame, Microscope

__all__ = ["RoiReadout"]


class RoiReadout:
    """A high-resolution, windowed second readout of a :class:`Microscope`'s two cameras.

    Args:
        microscope: The plant's microscope (its scene, LED power, defocus and optics are
            followed at every capture).
        width: Sensor width of the readout in pixels, across the same field of view.
        height: Sensor height (default: the microscope's aspect ratio).
    """

    def __init__(self, microscope: Microscope, width: int = 512, height: int | None = None) -> None:
        if not isinstance(width, int) or not 64 <= width <= 2048:
            raise ValueError(f"width must be an int within 64..2048 pixels, got {width!r}")
        self.main = microscope
        self.width = width
        self.height = height or round(microscope.height * width / microscope.width)
        scene = microscope.scene
        ss = max(1, int(microscope.optics.supersample))
        vis = scene.model.vis.global_
        vis.offwidth = max(int(vis.offwidth), width * ss)
        vis.offheight = max(int(vis.offheight), self.height * ss)
        self._scope = Microscope(scene, width, self.height, microscope.optics)
        self._buffers = CameraBuffers()

    @property
    def pixel_um(self) -> float:
        """Object-plane size of one readout pixel."""
        return self.main.scene.geometry.pixel_um(self.width)

    def _check_window(self, window: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        r0, r1, c0, c1 = (int(v) for v in window)
        if not (0 <= r0 < r1 <= self.height and 0 <= c0 < c1 <= self.width):
            raise ValueError(
                f"readout window {window} is not inside the {self.width}x{self.height} sensor; "
                "expected 0 <= row0 < row1 <= height and 0 <= col0 < col1 <= width"
            )
        return r0, r1, c0, c1

    def render_clean(self, window: tuple[int, int, int, int]) -> tuple[Frame, Frame]:
        """The noise-free, sharp window of both views at the main microscope's LED power."""
        r0, r1, c0, c1 = self._check_window(window)
        scope = self._scope
        scope.led_power = self.main.led_power
        scope.invalidate()
        a, b = scope.render_clean()
        return a[r0:r1, c0:c1].copy(), b[r0:r1, c0:c1].copy()

    def capture(
        self,
        rng: np.random.Generator,
        cameras: tuple[CameraState, CameraState],
        read_noise_dn: float,
        window: tuple[int, int, int, int],
    ) -> tuple[Frame, Frame]:
        """Deliver one windowed frame per camera, with defocus, noise and faults applied.

        Args:
            rng: Source of sensor noise (keep it apart from the plant's streams, so the
                plant's frames stay as they are).
            cameras: The health of each camera (the plant's ``rig.cameras``).
            read_noise_dn: Ordinary read noise (8-bit counts).
            window: ``(row0, row1, col0, col1)`` of the sensor (``RoiLayout.readout_window``).

        Returns:
            Two ``(row1 - row0) × (col1 - col0) × 3`` uint8 frames, stamped in row 0.
        """
        r0, r1, c0, c1 = self._check_window(window)
        scope = self._scope
        scope.led_power = self.main.led_power
        defocus = self.main.defocus_um
        scope.invalidate()
        clean = scope.render_clean()
        # Blur a margin around the window (3σ + 1 px), so its borders are blurred by the
        # scene beyond them, as on a full sensor.
        sigma_px = scope.blur_sigma_um(defocus) / self.pixel_um
        m = (len(gaussian_kernel(sigma_px)) - 1) // 2 + 1
        a0, a1 = max(0, r0 - m), min(self.height, r1 + m)
        b0, b1 = max(0, c0 - m), min(self.width, c1 + m)

        def expose(k: int, noise_dn: float) -> Frame:
            region = scope.expose(clean[k][a0:a1, b0:b1], defocus, noise_dn, rng)
            return np.ascontiguousarray(region[r0 - a0 : r1 - a0, c0 - b0 : c1 - b0])

        return self._buffers.deliver(cameras, (r1 - r0, c1 - c0), read_noise_dn, expose)

    def forget_frames(self, *, reset_counters: bool = False) -> None:
        """Drop the last frames (a restarted camera), optionally restarting the counters."""
        self._buffers.forget(reset_counters=reset_counters)

    def close(self) -> None:
        """Free the readout's renderer (idempotent)."""
        self._scope.close()

    def __enter__(self) -> RoiReadout:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
