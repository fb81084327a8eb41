"""The binocular microscope: offscreen rendering, LED exposure, focus axis, sensor, faults.

Each view is rendered by MuJoCo (orthographic camera: a telecentric microscope objective), then
the optics and sensor are applied in image space: a Gaussian defocus blur whose width grows with
the focus-axis error, additive read noise, 8-bit quantisation and a frame-counter stamp in the
first pixels of row 0. A failed camera delivers black frames (no stamp), frozen frames (the last
frame again, stamp included) or very noisy frames.

Renderers are closed by :meth:`Microscope.close`; any still open at interpreter exit are closed
before MuJoCo tears its OpenGL display down (an unclosed renderer can crash the interpreter).
"""

from __future__ import annotations

import atexit
import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from medvla_sim.config import OpticsConfig
from medvla_sim.faults import CameraMode
from medvla_sim.imaging import gaussian_blur, luminance, write_stamp
from medvla_sim.scene import VIEW_NAMES, Scene

__all__ = ["CameraBuffers", "CameraState", "Microscope", "roi_slices"]

Frame = npt.NDArray[np.uint8]

_OPEN: weakref.WeakSet[Microscope] = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def _close_all() -> None:
    for scope in list(_OPEN):
        scope.close()


def _register_atexit() -> None:
    # Registered after the first GL context exists, so it runs before the EGL/OSMesa
    # module's own exit handler (atexit runs handlers last-in, first-out).
    global _ATEXIT_REGISTERED
    if not _ATEXIT_REGISTERED:
        atexit.register(_close_all)
        _ATEXIT_REGISTERED = True


def roi_slices(height: int, width: int) -> tuple[slice, slice]:
    """The region of interest of a frame: everything but a 2-pixel border and the stamp row."""
    return slice(2, height - 2), slice(2, width - 2)


@dataclass
class CameraState:
    """The health of one camera, as the fault injector sets it.

    Attributes:
        mode: The failure mode, or None when the camera works.
        noisy_sigma_dn: Noise of a camera failed in :attr:`CameraMode.NOISY` mode.
        extra_noise_dn: Transient extra noise (noise spikes) on the next frame.
    """

    mode: CameraMode | None = None
    noisy_sigma_dn: float = 40.0
    extra_noise_dn: float = 0.0


class CameraBuffers:
    """What each of the two cameras delivered last, and its frame counter.

    A camera's failure modes act here, whatever renders its frames: a frozen camera repeats
    its last frame (black before it ever delivered one), a black one delivers zeros, a noisy
    one more sensor noise; a frame actually exposed advances the camera's counter, stamped in
    the frame (perception tells a frozen camera by a counter that does not advance).
    """

    def __init__(self) -> None:
        self.last: list[Frame | None] = [None, None]
        self.counter = [0, 0]

    def deliver(
        self,
        cameras: tuple[CameraState, CameraState],
        shape: tuple[int, int],
        read_noise_dn: float,
        expose: Callable[[int, float], Frame],
    ) -> tuple[Frame, Frame]:
        """One ``shape`` frame per camera; ``expose(k, noise_dn)`` exposes camera ``k``."""
        out: list[Frame] = []
        for k in range(2):
            cam = cameras[k]
            last = self.last[k]
            if cam.mode is CameraMode.FROZEN and last is not None:
                frame = last.copy()
            elif cam.mode is CameraMode.BLACK or cam.mode is CameraMode.FROZEN:
                # black, or frozen before it ever delivered a frame (an empty buffer)
                frame = np.zeros((*shape, 3), dtype=np.uint8)
            else:
                var = read_noise_dn**2 + cam.extra_noise_dn**2
                if cam.mode is CameraMode.NOISY:
                    var += cam.noisy_sigma_dn**2
                frame = expose(k, math.sqrt(var))
                self.counter[k] += 1
                write_stamp(frame, self.counter[k])
            self.last[k] = frame
            out.append(frame)
        return out[0], out[1]

    def forget(self, *, reset_counters: bool = False) -> None:
        """Drop the last frames (a restarted camera), optionally restarting the counters."""
        self.last = [None, None]
        if reset_counters:
            self.counter = [0, 0]


class Microscope:
    """Two orthogonal microscope views of a :class:`~medvla_sim.scene.Scene`.

    Args:
        scene: The scene to render.
        width: Image width in pixels.
        height: Image height in pixels.
        optics: The optics and sensor model.

    Attributes:
        led_power: LED output, ``optics.led_min`` to 1; sets the exposure.
        defocus_um: Focus-axis position minus the needle plane (µm); 0 is sharp.
    """

    def __init__(self, scene: Scene, width: int, height: int, optics: OpticsConfig) -> None:
        self.scene = scene
        self.width = width
        self.height = height
        self.optics = optics
        self.led_power = 0.5
        self.defocus_um = 0.0
        self._renderer: mujoco.Renderer | None = None
        self._ss = max(1, int(optics.supersample))
        try:
            self._renderer = mujoco.Renderer(scene.model, height * self._ss, width * self._ss)
        except Exception as err:
            raise RuntimeError(
                f"could not create a MuJoCo offscreen renderer ({type(err).__name__}: {err}); "
                "offscreen rendering needs EGL (libegl1 + Mesa) or OSMesa (libosmesa6). Set "
                "MUJOCO_GL=egl or MUJOCO_GL=osmesa before importing sim."
            ) from err
        _OPEN.add(self)
        _register_atexit()
        self._clean: tuple[Frame, Frame] | None = None
        self._buffers = CameraBuffers()

    # -- optics -------------------------------------------------------------------------------

    def blur_sigma_um(self, defocus_um: float | None = None) -> float:
        """Defocus blur (Gaussian σ in the object plane, µm) at ``defocus_um`` (default: now)."""
        d = self.defocus_um if defocus_um is None else defocus_um
        return self.optics.blur_um_per_um * abs(d)

    def focus_score(self, defocus_um: float | None = None) -> float:
        """The true normalised focus (1 sharp, 0 very blurred) at ``defocus_um``."""
        s = self.blur_sigma_um(defocus_um) / self.optics.focus_scale_um
        return math.exp(-0.5 * s * s)

    def set_led(self, power: float) -> None:
        """Set the LED output (clipped to ``[led_min, 1]``)."""
        self.led_power = float(np.clip(power, self.optics.led_min, 1.0))
        self.invalidate()

    def set_defocus(self, defocus_um: float) -> None:
        """Move the focus axis (clipped to its travel)."""
        r = self.optics.focus_range_um
        self.defocus_um = float(np.clip(defocus_um, -r, r))

    # -- rendering ----------------------------------------------------------------------------

    def invalidate(self) -> None:
        """Forget the cached clean render (call after the scene or the LED changed)."""
        self._clean = None

    def render_clean(self) -> tuple[Frame, Frame]:
        """Render both views, sharp and noise-free (cached until :meth:`invalidate`)."""
        if self._clean is None:
            r = self._require_renderer()
            self.scene.set_led(self.led_power)
            frames = []
            for name in VIEW_NAMES:
                r.update_scene(self.scene.data, camera=name)
                frames.append(self._downsample(r.render()))
            self._clean = (frames[0], frames[1])
        return self._clean

    def _downsample(self, img: Frame) -> Frame:
        s = self._ss
        if s == 1:
            return np.array(img, dtype=np.uint8, copy=True)
        acc = np.zeros((self.height, self.width, 3), dtype=np.uint16)
        for i in range(s):
            for j in range(s):
                acc += img[i::s, j::s]
        out: Frame = ((acc + (s * s) // 2) // (s * s)).astype(np.uint8)
        return out

    def true_exposure(self) -> float:
        """Mean brightness of the region of interest of the clean views (the true exposure)."""
        rows, cols = roi_slices(self.height, self.width)
        a, b = self.render_clean()
        return float((luminance(a[rows, cols]).mean() + luminance(b[rows, cols]).mean()) / 2)

    def expose(
        self,
        clean: Frame,
        defocus_um: float,
        noise_dn: float,
        rng: np.random.Generator | None,
    ) -> Frame:
        """Apply defocus blur, read noise and 8-bit quantisation to a clean view."""
        img = clean.astype(np.float32)
        sigma_px = self.blur_sigma_um(defocus_um) / (self.scene.geometry.pixel_um(self.width))
        img = gaussian_blur(img, sigma_px)
        if noise_dn > 0 and rng is not None:
            noise = rng.standard_normal(img.shape, dtype=np.float32)
            noise *= np.float32(noise_dn)
            img += noise
        np.rint(img, out=img)
        np.clip(img, 0, 255, out=img)
        return img.astype(np.uint8)

    def capture(
        self,
        rng: np.random.Generator,
        cameras: tuple[CameraState, CameraState],
        read_noise_dn: float,
    ) -> tuple[Frame, Frame]:
        """Deliver one frame per camera, with the cameras' faults applied.

        Args:
            rng: Source of sensor noise.
            cameras: The health of each camera.
            read_noise_dn: Ordinary read noise (8-bit counts).

        Returns:
            Two ``H×W×3`` uint8 frames.
        """
        clean = self.render_clean()
        return self._buffers.deliver(
            cameras,
            (self.height, self.width),
            read_noise_dn,
            lambda k, noise_dn: self.expose(clean[k], self.defocus_um, noise_dn, rng),
        )

    def forget_frames(self, *, reset_counters: bool = False) -> None:
        """Drop the cameras' last frames (a restarted camera has nothing to repeat).

        Args:
            reset_counters: Also restart the frame counters at zero (a new episode, so the
                same seed gives the same frames).
        """
        self._buffers.forget(reset_counters=reset_counters)

    def _require_renderer(self) -> mujoco.Renderer:
        if self._renderer is None:
            raise RuntimeError("the microscope is closed; create a new plant")
        return self._renderer

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._renderer is None

    def close(self) -> None:
        """Free the renderer and its OpenGL context (idempotent)."""
        r, self._renderer = self._renderer, None
        if r is not None:
            r.close()
        _OPEN.discard(self)
