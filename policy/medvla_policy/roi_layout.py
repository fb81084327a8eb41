"""Where the region of interest is cut (issue 25): the layout, from calibration alone.

Plain Python (no numpy), so the prompt can name the ROI's size and pixel without loading the
image code; :mod:`medvla_policy.roi` cuts the crops (and re-exports these names).

Example:
    >>> layout = RoiLayout()
    >>> round(layout.pixel_um(ROI_SENSOR_SIZE[0]), 3)
    1.953
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from medvla_safety.errors import MedVLAError

__all__ = ["ROI_IMAGES", "ROI_SENSOR_SIZE", "ROI_VERSION", "RoiInputError", "RoiLayout"]

#: Bumped whenever the crop's placement or size changes (a dataset names the version it used).
ROI_VERSION = "roi-v1"

#: How many ROI images a prompt carries after the camera views (one per camera).
ROI_IMAGES = 2

#: ``(width, height)`` of the high-resolution sensor the ROI is read from (1.953 µm per pixel).
ROI_SENSOR_SIZE = (512, 512)


class RoiInputError(MedVLAError, ValueError):
    """The frames given to :func:`build_roi` cannot be cropped (shape, dtype, values)."""


def _floor_half(x: float) -> int:
    """Round half up (not to even), so a window's start never depends on float ties."""
    return math.floor(x + 0.5)


@dataclass(frozen=True)
class RoiLayout:
    """Where the ROI windows sit, from the microscope's calibration (never from a scene).

    The defaults match :class:`medvla_sim.scene.Geometry` (a test checks).

    Attributes:
        fov_um: Horizontal field of view of each microscope.
        view_bottom_um: Image-vertical coordinate of the image's bottom edge (relative to the
            nominal hole).
        view_tilt_deg: Elevation of the microscopes above the film.
        hover_height_um: Height of the tip above the film while aligning.
        width_um: Width of both windows, centred on the nominal hole's column.
        tip_height_um: Height of the tip window, centred on the nominal hover row.
        hole_height_um: Height of the hole window, centred on the nominal hole row.
        max_pixel_um: Frames coarser than this are refused (issue 25 asks for ≤ 2 µm).
    """

    fov_um: float = 1000.0
    view_bottom_um: float = -250.0
    view_tilt_deg: float = 30.0
    hover_height_um: float = 450.0
    width_um: float = 343.75
    tip_height_um: float = 187.5
    hole_height_um: float = 93.75
    max_pixel_um: float = 2.0

    def pixel_um(self, width: int) -> float:
        """Object-plane size of a pixel of a frame ``width`` pixels wide."""
        return self.fov_um / width

    def windows(self, width: int, height: int) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
        """(rows, cols) of the tip window and of the hole window in a full frame.

        Any resolution is accepted here (the probe uses it on 112 px views too); only
        :func:`build_roi` insists on ≤ :attr:`max_pixel_um`.
        """
        p = self.pixel_um(width)
        u0 = width / 2 - 0.5
        centre_up = self.view_bottom_um + self.fov_um * height / width / 2
        v_hole = height / 2 - 0.5 + centre_up / p
        v_tip = v_hole - self.hover_height_um * math.cos(math.radians(self.view_tilt_deg)) / p

        def span(centre: float, size_um: float) -> slice:
            n = max(1, _floor_half(size_um / p))
            start = _floor_half(centre - (n - 1) / 2)
            return slice(start, start + n)

        cols = span(u0, self.width_um)
        return (span(v_tip, self.tip_height_um), cols), (span(v_hole, self.hole_height_um), cols)

    def readout_window(self, width: int, height: int) -> tuple[int, int, int, int]:
        """``(row0, row1, col0, col1)`` of the sensor window an ROI readout delivers.

        The bounding box of both windows, plus one row above for the frame stamp.
        """
        (tip_rows, cols), (hole_rows, _) = self.windows(width, height)
        r0, r1 = tip_rows.start - 1, hole_rows.stop
        if r0 < 0 or r1 > height or cols.start < 0 or cols.stop > width:
            raise RoiInputError(
                f"the ROI windows (rows {r0}..{r1}, columns {cols.start}..{cols.stop}) do not "
                f"fit a {width}x{height} frame; use the plant's aspect ratio (height >= "
                f"0.85 x width)"
            )
        return r0, r1, cols.start, cols.stop
