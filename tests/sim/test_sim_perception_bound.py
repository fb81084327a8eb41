"""The spec's perception bound holds over random scenes whenever vision is ready.

The bound is read from the spec (``constants.perception_bound_um``); it is the assumption the
prover relies on for INSERT's safety, so it must be measured, not assumed.
"""

from __future__ import annotations

import numpy as np
import pytest

import medvla_sim as sim
from medvla_sim.perception_eval import ErrorReport, evaluate
from tests.sim.simtest_support import align_window_um, bound_validity, clearance_um, spec_constant


def _evaluate(plant: sim.ImplantationPlant, seed: int, n: int, **kw: float) -> ErrorReport:
    return evaluate(plant, np.random.default_rng(seed), n, ready=bound_validity(), **kw)


def test_spec_premise() -> None:
    """The alignment window plus the perception bound stays inside the clearance."""
    bound = spec_constant("perception_bound_um")
    for window, clearance in zip(align_window_um(), clearance_um(), strict=True):
        assert window + bound <= clearance


def _check(report: ErrorReport, min_ready: int) -> None:
    bound = spec_constant("perception_bound_um")
    assert report.n_ready >= min_ready
    assert report.missed_failures == 0
    worst = report.worst(3)
    assert report.max_x_um <= bound, worst
    assert report.max_y_um <= bound, worst
    # Bad frames are flagged, never measured: ready scenes never carry a failed camera.
    assert all(r.scene.failure is None for r in report.results if r.vision_ready)


def test_perception_bound_holds(plant: sim.ImplantationPlant) -> None:
    _check(_evaluate(plant, 2024, 300), min_ready=60)


@pytest.mark.slow
def test_perception_bound_holds_over_many_scenes(plant: sim.ImplantationPlant) -> None:
    _check(_evaluate(plant, 7, 2000), min_ready=450)


def test_errors_are_unbiased(plant: sim.ImplantationPlant) -> None:
    report = _evaluate(plant, 5, 150, p_extra_noise=0.0, p_failure=0.0)
    ready = [r for r in report.results if r.vision_ready]
    dx = np.array([r.err_x_um - r.true_err_x_um for r in ready])
    dy = np.array([r.err_y_um - r.true_err_y_um for r in ready])
    assert abs(dx.mean()) < 0.15 and abs(dy.mean()) < 0.15
    exp = np.array([r.exposure - r.true_exposure for r in report.results if r.camera_ok])
    assert np.abs(exp).max() < 0.01
