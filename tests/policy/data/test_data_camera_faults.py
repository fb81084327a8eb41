"""Camera-down rows are rendered the ways the plant's cameras fail (issue 25 §3)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from medvla_policy.roi import frame_noise_dn

from .conftest import MISALIGNED

# Load triton (through the trainer) before this module renders with Mesa: a later triton
# import would crash (see medvla_policy.model.stack), and the modules after this one need it.
pytest.importorskip("transformers.trainer")


@pytest.fixture(scope="module")
def renderer() -> Any:
    from medvla_policy.data.render import SimRenderer

    r = SimRenderer(64, 64, roi=True)
    r.start(11)
    yield r
    r.close()


def _noise(frame: Any) -> float:
    return frame_noise_dn(np.asarray(frame)[1:, :, 1].astype(np.float32))


def test_black_frozen_and_noisy_cameras_look_as_they_fail(renderer: Any) -> None:
    live = renderer.render(MISALIGNED)
    down = {**MISALIGNED, "camera_ok": False}
    black = renderer.render({**down, "camera_fault": "black"})
    frozen = renderer.render({**down, "camera_fault": "frozen"})
    noisy = renderer.render({**down, "camera_fault": "noisy"})
    assert all(int(f.max()) == 0 for f in black)
    # frozen after a black frame: the camera still repeats a real frame, not black
    assert all(int(f.max()) > 100 for f in frozen)
    assert all(_noise(n) > 4 * _noise(v) for n, v in zip(noisy, live, strict=True))
    assert all(int(f.max()) == 0 for f in renderer.render(down))  # no fault named: black


def test_a_frozen_camera_repeats_the_last_frame_it_delivered(renderer: Any) -> None:
    live = renderer.render({**MISALIGNED, "err_x_um": 12.0})
    frozen = renderer.render({**MISALIGNED, "camera_ok": False, "camera_fault": "frozen"})
    assert all(np.array_equal(a, b) for a, b in zip(live, frozen, strict=True))
