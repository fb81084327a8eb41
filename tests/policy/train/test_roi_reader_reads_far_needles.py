"""Issue 25: the ROI reader reads needles beyond the ROI from the views (reader ``roi-reader-v2``).

A needle far out on one axis is also out of the ROI on the other: the microscopes look down at
30°, so an offset along a camera's line of sight moves the tip up or down in its image, out of
the tip window. The views' (coarse) reading then takes over on both axes, and it looks at the
views' whole height above the film, where the tip is, not only at the tip window's rows.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")


class _Net:
    """A stand-in network: fixed outputs (exposure, focus, fine x, y, coarse x, y; /100 µm)."""

    def __init__(self, fine: tuple[float, float], coarse: tuple[float, float]) -> None:
        self.out = torch.tensor([[0.5, 0.8, *(v / 100 for v in (*fine, *coarse))]])
        self.views: list[Any] = []

    def __call__(self, roi: Any, view: Any) -> Any:
        self.views.append(view)
        return self.out


def _images(side: int = 128) -> list[Any]:
    views = [np.full((side, side, 3), 90, np.uint8) for _ in range(2)]
    rois = [np.full((144, 176, 3), 90, np.uint8) for _ in range(2)]
    return [*views, *rois]


def _estimate(fine: tuple[float, float], coarse: tuple[float, float]) -> tuple[float, float]:
    from medvla_policy.model.roi_reader import RoiReaderModel

    e = RoiReaderModel(_Net(fine, coarse), {}).estimate(_images())
    return round(e["err_x_um"], 3), round(e["err_y_um"], 3)


def test_the_roi_reads_a_needle_it_holds() -> None:
    assert _estimate((3.0, -2.0), (3.4, -2.5)) == (3.0, -2.0)
    assert _estimate((100.0, -140.0), (101.0, -141.0)) == (100.0, -141.0)  # y past the ROI's


def test_the_views_read_both_axes_where_the_tip_leaves_the_tip_window() -> None:
    from medvla_policy.model.roi_reader import DEPTH_LIMIT_UM

    # x inside the ROI's columns, but y moves the tip out of camera 1's tip window
    far = DEPTH_LIMIT_UM + 50.0
    assert _estimate((3.0, 99.0), (10.0, far)) == (10.0, far)
    assert _estimate((-99.0, 4.0), (-far, 5.0)) == (-far, 5.0)


def test_the_views_reading_sees_the_whole_height_above_the_film() -> None:
    from medvla_policy.model.roi_reader import RoiReaderModel
    from medvla_policy.roi_layout import RoiLayout

    images = _images()
    images[0][0, 100] = 250  # a needle's shaft at the top of camera 1's view
    net = _Net((0.0, 0.0), (0.0, 0.0))
    RoiReaderModel(net, {}).estimate(images)
    (view,) = net.views
    _, (hole, _) = RoiLayout().windows(128, 128)
    assert tuple(view.shape) == (1, 2, hole.stop, 128)  # top row down to the hole window
    assert float(view[0, 0, 0].max()) == pytest.approx(250 / 255, abs=1e-6)
