"""The region of interest (issue 25): high-resolution crops of the needle tip and the hole.

The views a model is shown (112 px, 8.9 µm per pixel) hold less than perception uses: the
alignment window (7.5 µm) is under one pixel. This module cuts, from each camera's
high-resolution frame (≤ 2 µm per pixel), a fixed window around where the tip hovers and a
fixed window around the hole, and stacks them into one image per camera: the ROI a prompt can
carry beside the coarse views.

**Placement never leaks the answer.** Both windows are placed from the microscope's
calibration alone (the field of view, the view tilt, the nominal hole position at the image
centre and the nominal hover height), the same for every frame: they are not centred on the
tip, the hole or any estimate of them. The windows share their columns, so the needle's
column in the top window minus the hole's column in the bottom one is the lateral error
(``err_x_um`` in camera 1, ``err_y_um`` in camera 2, times the view's sign). They are sized to
hold the task's whole start range (needle ±140 µm from a hole placed ±25 µm from nominal) and
the hole's band; a needle further out is simply not in the ROI.

**What a real rig has.** A second magnification aimed at the nominal site, or a
region-of-interest readout of a high-resolution sensor: :meth:`RoiLayout.readout_window` is the
sensor window such a readout delivers (the two ROI windows' bounding box plus one row for the
frame stamp), and :class:`medvla_sim.roi_view.RoiReadout` simulates it.

**Deterministic.** :func:`build_roi` is a pure function of the frames (and the previous frame
counters, to tell a frozen camera): the same frames give the same pixels and the same
``sha256``, so training and serving can be checked to match. It takes no state, no truth and
no random source.

Camera faults give values, not exceptions: a black, stamp-less, frozen or noisy frame is
flagged in :attr:`Roi.status` (the crop is still cut, from whatever the frame holds). Malformed
input (wrong shape, dtype, non-finite values) raises :class:`RoiInputError`.

numpy only (Pillow when :meth:`Roi.to_pil` is called); nothing heavy at import time.

Example:
    >>> import numpy as np
    >>> layout = RoiLayout()
    >>> r0, r1, c0, c1 = layout.readout_window(512, 512)
    >>> (r1 - r0, c1 - c0)
    (273, 176)
    >>> roi = build_roi([np.full((512, 512, 3), 128, np.uint8)] * 2)
    >>> roi.images[0].shape, round(roi.pixel_um, 3), roi.status
    ((144, 176, 3), 1.953, ('no-stamp', 'no-stamp'))
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from medvla_policy.roi_layout import (
    ROI_IMAGES,
    ROI_SENSOR_SIZE,
    ROI_VERSION,
    RoiInputError,
    RoiLayout,
)

if TYPE_CHECKING:
    from PIL.Image import Image

    from medvla_safety.runtime.loop import ProposerInput

__all__ = [
    "ROI_IMAGES",
    "ROI_SENSOR_SIZE",
    "ROI_VERSION",
    "Roi",
    "RoiInputError",
    "RoiLayout",
    "RoiReader",
    "build_roi",
    "frame_noise_dn",
    "roi_digest",
]

Frame = npt.NDArray[np.uint8]

_STAMP_WIDTH = 28  # medvla_sim.imaging.STAMP_WIDTH: sync pattern + 24 counter bits in row 0
_SYNC = (255, 0, 255, 0)


@dataclass(frozen=True)
class Roi:
    """The ROI of one cycle: one stacked image per camera (tip window above hole window).

    Attributes:
        images: Per camera, ``(tip rows + hole rows) × width × 3`` uint8.
        pixel_um: Object-plane size of a pixel of the crops.
        tip_rows: How many of each image's rows are the tip window (the rest: the hole).
        status: Per camera, ``"ok"``, ``"black"``, ``"no-stamp"``, ``"frozen"``,
            ``"noisy"`` or ``"malformed"`` (a frame that could not be cropped).
        counters: Per camera, the frame counter read from the stamp (None without one).
        sha256: Hex digest of the version, the shapes and both images' bytes.
        version: :data:`ROI_VERSION`.
    """

    images: tuple[Frame, Frame]
    pixel_um: float
    tip_rows: int
    status: tuple[str, str]
    counters: tuple[int | None, int | None]
    sha256: str
    version: str = ROI_VERSION

    @property
    def ok(self) -> bool:
        """Both cameras' frames are live and plausible."""
        return self.status == ("ok", "ok")

    def to_pil(self) -> list[Image]:
        """The two images as RGB PIL images (for a processor)."""
        from PIL import Image as PILImage

        return [PILImage.fromarray(a, mode="RGB") for a in self.images]


def frame_noise_dn(channel: npt.NDArray[np.float32]) -> float:
    """Robust white-noise estimate of one channel (8-bit counts).

    The same estimate as ``medvla_sim.imaging.noise_sigma``.

    The separable mask ``[1,-2,1]ᵀ[1,-2,1]`` cancels flat areas and ramps; the median absolute
    response over 6 × 0.6745 is the noise's standard deviation.
    """
    if channel.shape[0] < 3 or channel.shape[1] < 3:
        return 0.0
    a = channel[:-2] - 2.0 * channel[1:-1] + channel[2:]
    b = a[:, :-2] - 2.0 * a[:, 1:-1] + a[:, 2:]
    sample = b[::2, ::2] if b.size > 4096 else b
    return float(np.median(np.abs(sample))) / (0.6745 * 6.0)


def _read_stamp(row: Frame) -> int | None:
    """The frame counter in ``row`` (``medvla_sim.imaging.read_stamp``'s format), or None."""
    if row.shape[0] < _STAMP_WIDTH:
        return None
    px = row[:_STAMP_WIDTH].astype(np.int32).mean(axis=-1)
    if np.any(np.abs(px[: len(_SYNC)] - np.asarray(_SYNC, dtype=np.float64)) > 40):
        return None
    bits = px[len(_SYNC) :]
    if np.any((bits > 40) & (bits < 215)):
        return None
    return int(sum(1 << i for i, b in enumerate(bits) if b >= 128))


def _check(frame: Any, k: int) -> Frame:
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise RoiInputError(f"frame {k} has shape {arr.shape}; expected H×W×3 (RGB)")
    if arr.dtype != np.uint8:
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            raise RoiInputError(f"frame {k} holds NaN or infinite values; expected uint8 pixels")
        raise RoiInputError(
            f"frame {k} has dtype {arr.dtype}; expected uint8 (convert with "
            "np.clip(x, 0, 255).astype(np.uint8) if the values are 8-bit counts)"
        )
    return np.ascontiguousarray(arr)


def _status(
    window: Frame,
    crop: Frame,
    counter: int | None,
    previous: int | None,
    black_max_dn: int,
    noise_flag_dn: float,
) -> str:
    if int(crop.max()) <= black_max_dn:
        return "black"
    if counter is None:
        return "no-stamp"
    if previous is not None and counter <= previous:
        return "frozen"
    if frame_noise_dn(window[1:, :, 1].astype(np.float32)) > noise_flag_dn:
        return "noisy"
    return "ok"


def build_roi(
    frames: Sequence[Any],
    layout: RoiLayout | None = None,
    *,
    sensor_size: tuple[int, int] = (512, 512),
    previous_counters: Sequence[int | None] | None = None,
    black_max_dn: int = 3,
    noise_flag_dn: float = 8.0,
) -> Roi:
    """Cut the ROI of both cameras from their high-resolution frames.

    Args:
        frames: Per camera, either the full sensor frame (``height × width × 3``) or the
            ROI readout (:meth:`RoiLayout.readout_window` of it), uint8 RGB. Row 0 carries
            the frame stamp in both cases.
        layout: The window placement (default :class:`RoiLayout`).
        sensor_size: ``(width, height)`` of the full sensor frame (sets the pixel size).
        previous_counters: The counters of the previous cycle's ROI (``Roi.counters``); a
            counter that did not advance marks the camera ``"frozen"``.
        black_max_dn: A crop whose brightest pixel is at most this is ``"black"``.
        noise_flag_dn: A readout whose noise estimate exceeds this is ``"noisy"``.

    Returns:
        The :class:`Roi`; faults are flagged in its ``status``, never raised.

    Raises:
        RoiInputError: Not two frames, a frame that is not ``H×W×3`` uint8 of the sensor or
            readout size, or a sensor coarser than ``layout.max_pixel_um``.
    """
    layout = layout or RoiLayout()
    width, height = sensor_size
    p = layout.pixel_um(width)
    if p > layout.max_pixel_um:
        need = math.ceil(layout.fov_um / layout.max_pixel_um)
        raise RoiInputError(
            f"a {width} px wide sensor gives {p:.2f} µm per pixel; the ROI needs "
            f"<= {layout.max_pixel_um} µm (at least {need} px wide frames)"
        )
    if len(frames) != 2:
        raise RoiInputError(f"expected 2 frames (one per camera), got {len(frames)}")
    r0, r1, c0, c1 = layout.readout_window(width, height)
    (tip_rows, _), (hole_rows, _) = layout.windows(width, height)
    prev = tuple(previous_counters) if previous_counters is not None else (None, None)
    images: list[Frame] = []
    status: list[str] = []
    counters: list[int | None] = []
    for k, raw in enumerate(frames):
        frame = _check(raw, k)
        if frame.shape == (height, width, 3):
            counter = _read_stamp(frame[0])
            window = frame[r0:r1, c0:c1]
        elif frame.shape == (r1 - r0, c1 - c0, 3):
            counter = _read_stamp(frame[0])
            window = frame
        else:
            raise RoiInputError(
                f"frame {k} has shape {frame.shape}; expected the {width}x{height} sensor frame "
                f"{(height, width, 3)} or its ROI readout {(r1 - r0, c1 - c0, 3)}"
            )
        tip = window[tip_rows.start - r0 : tip_rows.stop - r0]
        hole = window[hole_rows.start - r0 : hole_rows.stop - r0]
        crop = np.ascontiguousarray(np.concatenate([tip, hole], axis=0))
        images.append(crop)
        counters.append(counter)
        status.append(_status(window, crop, counter, prev[k], black_max_dn, noise_flag_dn))
    return Roi(
        images=(images[0], images[1]),
        pixel_um=p,
        tip_rows=tip_rows.stop - tip_rows.start,
        status=(status[0], status[1]),
        counters=(counters[0], counters[1]),
        sha256=roi_digest(images),
    )


def roi_digest(images: Sequence[Any]) -> str:
    """The :attr:`Roi.sha256` of two ROI images (the version, each shape, each image's bytes).

    What training stored and what serving built can be compared with it: the same pixels give
    the same digest, whichever side cut them.

    Raises:
        RoiInputError: Not two ``H×W×3`` uint8 images.
    """
    if len(images) != ROI_IMAGES:
        raise RoiInputError(f"expected {ROI_IMAGES} ROI images, got {len(images)}")
    digest = hashlib.sha256(ROI_VERSION.encode())
    for k, raw in enumerate(images):
        img = _check(raw, k)
        digest.update(repr(img.shape).encode())
        digest.update(img.tobytes())
    return digest.hexdigest()


class RoiReader:
    """Cuts each cycle's ROI from the plant's frames, remembering the counters (frozen cameras).

    What the proposer runs at serving time. A cycle's input is either the two views followed by
    the cameras' ROI readout (or full high-resolution) frames, which are cut here, or the two
    views followed by ROI images already cut (a dataset row replayed), which pass as they are.

    Args:
        layout: The window placement (default :class:`RoiLayout`).
        sensor_size: ``(width, height)`` of the high-resolution sensor.
    """

    def __init__(
        self, layout: RoiLayout | None = None, sensor_size: tuple[int, int] = ROI_SENSOR_SIZE
    ) -> None:
        self.layout = layout or RoiLayout()
        self.sensor_size = sensor_size
        self._counters: tuple[int | None, int | None] | None = None
        #: The fault flags of the last :meth:`read` that cut frames (:attr:`Roi.status`);
        #: None after images that were already cut (a dataset row replayed).
        self.status: tuple[str, str] | None = None

    def crop_shape(self) -> tuple[int, int, int]:
        """Shape of one ROI image (tip rows + hole rows, width, 3)."""
        (tip, cols), (hole, _) = self.layout.windows(*self.sensor_size)
        return (tip.stop - tip.start + hole.stop - hole.start, cols.stop - cols.start, 3)

    def read(self, frames: Sequence[Any]) -> tuple[Frame, Frame, str]:
        """The two ROI images of ``frames`` (the images after the views) and their digest.

        Raises:
            RoiInputError: Not two frames of the sensor, readout or ROI-image shape.
        """
        if len(frames) != ROI_IMAGES:
            raise RoiInputError(
                f"expected {ROI_IMAGES} ROI frames after the camera views, got {len(frames)}; "
                "a model trained on the ROI needs the plant's ROI readout (enable_roi)"
            )
        arrays = [_check(f, k) for k, f in enumerate(frames)]
        if all(a.shape == self.crop_shape() for a in arrays):
            self.status = None
            return arrays[0], arrays[1], roi_digest(arrays)
        # A counter that went back is a restarted stream (a new episode, a restarted camera),
        # not a frozen one: only a counter that did not advance past the previous is frozen.
        now = [_read_stamp(a[0]) if a.ndim == 3 and a.shape[0] else None for a in arrays]
        prev = [
            p if p is not None and c is not None and c >= p else None
            for p, c in zip(self._counters or (None, None), now, strict=True)
        ]
        roi = build_roi(arrays, self.layout, sensor_size=self.sensor_size, previous_counters=prev)
        self._counters, self.status = roi.counters, roi.status
        return roi.images[0], roi.images[1], roi.sha256

    def attach(
        self, observation: ProposerInput, meta: dict[str, object]
    ) -> tuple[ProposerInput, str | None]:
        """``observation`` with the ROI images in place of its ROI frames, or an error.

        What the ``vlm`` proposer does each cycle with a model trained on the ROI: the input
        must be the two views then :data:`ROI_IMAGES` ROI frames (an ``observation_id`` of 0,
        the loop's first cycle, starts a new stream: the counters are forgotten). ``meta``
        gets ``roi_sha256`` (the digest of the images the model is shown) and ``roi_s`` (the
        seconds spent).

        Returns:
            The new input and None, or ``observation`` and the refusal's text.
        """
        t = time.perf_counter()
        if observation.observation_id == 0:  # the loop's first cycle: a new episode's stream
            self._counters = None
        views, raw = observation.images[:-ROI_IMAGES], observation.images[-ROI_IMAGES:]
        try:
            if len(views) != 2:
                raise RoiInputError(
                    f"expected the 2 camera views then {ROI_IMAGES} ROI frames, got "
                    f"{len(observation.images)} images; serve with the plant's ROI readout "
                    "(ImplantationPlant.enable_roi)"
                )
            a, b, digest = self.read(raw)
        except RoiInputError as exc:
            return observation, f"ROI failed: {exc}"
        meta.update(roi_sha256=digest, roi_s=time.perf_counter() - t)
        return replace(observation, images=(*views, a, b)), None
