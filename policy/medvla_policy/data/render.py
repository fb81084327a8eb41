"""Stage 1b: both microscope views consistent with each situation, from the MuJoCo plant.

:class:`SimRenderer` (the default :class:`Renderer`) puts the simulated platform into each
state as ``fuzz --render`` does (:meth:`sim.ImplantationPlant.set_state`: the needle at the
state's error from the hole, the LED for its exposure, the focus axis for its focus, black
frames when the camera is down) and captures both cameras with sensor noise. Frames are encoded
as PNG for the dataset's ``images`` column.

The plant is reset once per shard with the shard's seed (a new hole placement), so the images
of a seed do not depend on how many workers rendered them.

With ``roi=True`` (``datagen --roi``) the renderer also reads each camera's region of interest
through the plant's second magnification (:meth:`medvla_sim.ImplantationPlant.enable_roi`,
512 px across the field, 1.95 µm per pixel) and cuts it with
:func:`medvla_policy.roi.build_roi`: four images per state, the two views then the two ROI
images, exactly what the proposer builds at serving time from the plant's frames.

A state may carry ``camera_fault`` (``black``, ``frozen`` or ``noisy``): with ``camera_ok``
false the cameras then fail that way (``datagen --camera-faults``). A frozen camera repeats the
last frame it delivered (the previous state's: a stale scene); before its first frame the
renderer delivers one live frame first (also after a black one), so a frozen frame is never
black.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any, Protocol

__all__ = ["CAMERA_FAULTS", "Renderer", "SimRenderer", "encode_png"]

#: The ways a failed camera shows in its frames (``medvla_sim.faults.CameraMode``'s values).
CAMERA_FAULTS = ("black", "frozen", "noisy")


class Renderer(Protocol):
    """Renders the camera views of a state."""

    def start(self, seed: int) -> None:
        """Begin a shard (reseeds whatever is random about the views)."""
        ...

    def render(self, state: Mapping[str, Any]) -> tuple[Any, ...]:
        """The views (``H×W×3`` uint8 arrays), one per camera."""
        ...

    def close(self) -> None:
        """Release the renderer."""
        ...


def encode_png(frame: Any) -> bytes:
    r"""A frame as PNG bytes (fast compression: the views are noisy, higher levels gain little).

    Example:
        >>> import numpy as np
        >>> encode_png(np.zeros((4, 4, 3), np.uint8))[:4]
        b'\x89PNG'
    """
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


class SimRenderer:
    """The MuJoCo implantation platform as a renderer (extra ``sim``).

    Args:
        width: Image width in pixels.
        height: Image height in pixels.
        roi: Also render and cut the two ROI images (after the views).
    """

    def __init__(self, width: int = 128, height: int = 128, *, roi: bool = False) -> None:
        self.width, self.height, self.roi = width, height, roi
        self._plant: Any = None
        self._delivered = False
        self._reader: Any = None

    def start(self, seed: int) -> None:
        """Reset the platform with ``seed`` (hole placement and sensor noise)."""
        if self._plant is None:
            from medvla_sim.fuzzing import SimPlantFactory

            self._plant = SimPlantFactory(width=self.width, height=self.height)()
            if self.roi:
                from medvla_policy.roi import RoiReader

                self._reader = RoiReader()
                r0, r1, c0, c1 = self._reader.layout.readout_window(*self._reader.sensor_size)
                self._plant.enable_roi(self._reader.sensor_size[0], (r0, r1, c0, c1))
        self._plant.reset(seed=seed % (2**32))
        self._delivered = False

    def render(self, state: Mapping[str, Any]) -> tuple[Any, ...]:
        """Both views of ``state`` (images only: perception is not run), then its ROI images."""
        raw = self.render_raw(state)
        return self._cut(raw) if self.roi else raw

    def render_raw(self, state: Mapping[str, Any]) -> tuple[Any, ...]:
        """Both views, then (with ``roi``) both cameras' ROI readout frames (as served)."""
        if self._plant is None:
            self.start(0)
        frozen = not state.get("camera_ok", True) and state.get("camera_fault") == "frozen"
        if frozen and not self._delivered:  # a camera freezes on a frame it delivered
            self._capture({**state, "camera_ok": True})
        frames = self._capture(state)
        fault = None if state.get("camera_ok", True) else state.get("camera_fault", "black")
        if fault != "frozen":  # what a camera frozen next would repeat: a frame, or black
            self._delivered = fault != "black"
        return frames

    def _capture(self, state: Mapping[str, Any]) -> tuple[Any, ...]:
        plant = self._plant
        plant.set_state(state)
        rig = plant.rig
        views = rig.microscope.capture(rig.streams.sensor, rig.cameras, rig.read_noise_dn)
        return (*views, *plant.capture_roi()) if self.roi else tuple(views)

    def _cut(self, raw: tuple[Any, ...]) -> tuple[Any, ...]:
        """The views and the ROI images cut from the readout.

        A fresh reader per state: rows are independent samples, no counter carries across them.
        """
        from medvla_policy.roi import RoiReader

        a, b, _ = RoiReader(self._reader.layout, self._reader.sensor_size).read(raw[2:])
        return (raw[0], raw[1], a, b)

    def close(self) -> None:
        """Release the renderer (idempotent)."""
        if self._plant is not None:
            self._plant.close()
            self._plant = None
