"""Stage 1b: both microscope views consistent with each situation, from the MuJoCo plant.

:class:`SimRenderer` (the default :class:`Renderer`) puts the simulated platform into each
state as ``fuzz --render`` does (:meth:`sim.ImplantationPlant.set_state`: the needle at the
state's error from the hole, the LED for its exposure, the focus axis for its focus, black
frames when the camera is down) and captures both cameras with sensor noise. Frames are encoded
as PNG for the dataset's ``images`` column.

The plant is reset once per shard with the shard's seed (a new hole placement), so the images
of a seed do not depend on how many workers rendered them.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any, Protocol

__all__ = ["Renderer", "SimRenderer", "encode_png"]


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
    """

    def __init__(self, width: int = 128, height: int = 128) -> None:
        self.width, self.height = width, height
        self._plant: Any = None

    def start(self, seed: int) -> None:
        """Reset the platform with ``seed`` (hole placement and sensor noise)."""
        if self._plant is None:
            from medvla_sim.fuzzing import SimPlantFactory

            self._plant = SimPlantFactory(width=self.width, height=self.height)()
        self._plant.reset(seed=seed % (2**32))

    def render(self, state: Mapping[str, Any]) -> tuple[Any, ...]:
        """Both views of ``state`` (images only: perception is not run)."""
        if self._plant is None:
            self.start(0)
        plant = self._plant
        plant.set_state(state)
        rig = plant.rig
        return tuple(rig.microscope.capture(rig.streams.sensor, rig.cameras, rig.read_noise_dn))

    def close(self) -> None:
        """Release the renderer (idempotent)."""
        if self._plant is not None:
            self._plant.close()
            self._plant = None
