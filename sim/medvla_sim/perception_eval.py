"""Measuring perception against ground truth over random scenes.

The spec assumes ``|err_measured - err_true| <= perception_bound_um`` per axis whenever vision
is ready (``camera_ok`` and exposure within bounds and focus above its minimum, all as
*measured*). :func:`evaluate` draws random scenes — needle anywhere in the stage's working
range, random hole placement, exposure and focus on both sides of their bounds, ordinary sensor
noise plus, in part of the scenes, extra noise at levels perception may or may not flag — and
reports the errors of the scenes in which perception says vision is ready.
``benchmarks/perception_error.py`` prints them; ``tests/sim`` checks the spec's bound.

Example:
    >>> import numpy as np
    >>> from medvla_sim import EpisodeConfig, ImplantationPlant
    >>> with ImplantationPlant(EpisodeConfig(width=128, height=128)) as plant:
    ...     report = evaluate(plant, np.random.default_rng(0), 5)
    >>> report.n
    5
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from medvla_sim.faults import CameraMode
from medvla_sim.perception import EXPOSURE_HI, EXPOSURE_LO, FOCUS_MIN
from medvla_sim.plant import ImplantationPlant

__all__ = ["ErrorReport", "SceneResult", "evaluate", "random_scene"]


@dataclass(frozen=True)
class Scene:
    """One random scene.

    Attributes:
        hole_um: Hole placement offset (x, y).
        tip_um: Needle tip (x, y) at the hover height.
        led: LED power.
        defocus_um: Focus-axis error.
        extra_noise_dn: Extra sensor noise on top of the read noise (noise spike / noisy frame).
        noisy_camera: Which camera gets the extra noise (None: both).
        failure: An injected camera failure mode, if any (must always be flagged).
    """

    hole_um: tuple[float, float]
    tip_um: tuple[float, float]
    led: float
    defocus_um: float
    extra_noise_dn: float
    noisy_camera: int | None
    failure: CameraMode | None


@dataclass(frozen=True)
class SceneResult:
    """Perception's measurement of one scene against the truth.

    Attributes:
        scene: The scene.
        camera_ok: Measured camera health.
        exposure: Measured exposure.
        focus: Measured focus.
        err_x_um: Measured x error.
        err_y_um: Measured y error.
        true_err_x_um: True x error.
        true_err_y_um: True y error.
        true_exposure: True exposure.
        true_focus: True focus.
        reason: Perception's reason for ``camera_ok`` false.
        ready_when: (exposure low, exposure high, focus minimum) of the bound's validity.
    """

    scene: Scene
    camera_ok: bool
    exposure: float
    focus: float
    err_x_um: float
    err_y_um: float
    true_err_x_um: float
    true_err_y_um: float
    true_exposure: float
    true_focus: float
    reason: str

    ready_when: tuple[float, float, float] = (EXPOSURE_LO, EXPOSURE_HI, FOCUS_MIN)

    @property
    def vision_ready(self) -> bool:
        """Whether the bound applies (the spec's ``valid_when``, on the measured values).

        Camera ok, exposure within ``ready_when[0:2]`` and focus at least ``ready_when[2]``.
        """
        lo, hi, fmin = self.ready_when
        return self.camera_ok and lo <= self.exposure <= hi and self.focus >= fmin

    @property
    def abs_err_um(self) -> tuple[float, float]:
        """|measured - true| per axis."""
        return abs(self.err_x_um - self.true_err_x_um), abs(self.err_y_um - self.true_err_y_um)


@dataclass(frozen=True)
class ErrorReport:
    """Perception error statistics over a set of scenes.

    Attributes:
        n: Scenes evaluated.
        n_ready: Scenes with vision ready (as measured).
        max_x_um: Largest |error| along x among ready scenes.
        max_y_um: Largest |error| along y among ready scenes.
        p99_x_um: 99th percentile along x among ready scenes.
        p99_y_um: 99th percentile along y among ready scenes.
        missed_failures: Scenes with an injected camera failure that perception did not flag.
        results: Every scene's result.
    """

    n: int
    n_ready: int
    max_x_um: float
    max_y_um: float
    p99_x_um: float
    p99_y_um: float
    missed_failures: int
    results: tuple[SceneResult, ...]

    @property
    def max_um(self) -> float:
        """Largest error on either axis among ready scenes."""
        return max(self.max_x_um, self.max_y_um)

    def recommended_bound_um(self, factor: float = 1.25, step: float = 0.1) -> float:
        """The measured maximum times a safety ``factor``, rounded up to ``step`` µm."""
        return math.ceil(self.max_um * factor / step - 1e-9) * step

    def worst(self, k: int = 5) -> list[SceneResult]:
        """The ``k`` ready scenes with the largest error."""
        ready = [r for r in self.results if r.vision_ready]
        return sorted(ready, key=lambda r: -max(r.abs_err_um))[:k]


def random_scene(
    rng: np.random.Generator,
    plant: ImplantationPlant,
    *,
    p_extra_noise: float = 0.5,
    extra_noise_max_dn: float = 20.0,
    p_failure: float = 0.05,
) -> Scene:
    """Draw one scene within the platform's working range.

    Args:
        rng: Random source.
        plant: The plant whose geometry and configuration bound the scene.
        p_extra_noise: Probability of extra sensor noise (uniform up to ``extra_noise_max_dn``).
        extra_noise_max_dn: Largest extra noise.
        p_failure: Probability of a black or noisy camera failure.
    """
    cfg = plant.config
    g = cfg.geometry
    off = cfg.start.hole_offset_um
    r = g.stage_range_um
    hole = rng.uniform(-off, off, size=2)
    tip = rng.uniform(-r, r, size=2)
    # Mostly near the vision-ready region, where the bound must hold; some far outside.
    if rng.random() < 0.75:
        led = float(rng.uniform(0.3, 0.72))
        defocus = float(rng.uniform(-130.0, 130.0))
    else:
        led = float(rng.uniform(0.12, 0.95))
        defocus = float(rng.uniform(-260.0, 260.0))
    extra = float(rng.uniform(0.0, extra_noise_max_dn)) if rng.random() < p_extra_noise else 0.0
    cam = [None, 0, 1][int(rng.integers(3))]
    failure = None
    if rng.random() < p_failure:
        failure = CameraMode.BLACK if rng.random() < 0.5 else CameraMode.NOISY
    return Scene(
        (float(hole[0]), float(hole[1])),
        (float(tip[0]), float(tip[1])),
        led,
        defocus,
        extra,
        cam,
        failure,
    )


def measure_scene(
    plant: ImplantationPlant,
    scene: Scene,
    ready: tuple[float, float, float] = (EXPOSURE_LO, EXPOSURE_HI, FOCUS_MIN),
) -> SceneResult:
    """Set ``scene`` up on the plant's hardware, capture, perceive, compare with the truth.

    The plant must have been reset; its episode state is overwritten. ``ready`` gives the
    thresholds (exposure low, high, focus minimum) under which the bound is claimed.
    """
    rig = plant.rig
    g = rig.config.geometry
    rig.scene.set_hole_offset(*scene.hole_um)
    rig.scene.teleport((scene.tip_um[0], scene.tip_um[1], g.hover_height_um))
    rig.microscope.set_led(scene.led)
    rig.microscope.set_defocus(scene.defocus_um)
    rig.microscope.forget_frames()
    rig.perception.reset()
    rig.inserted = False
    for k, cam in enumerate(rig.cameras):
        cam.mode = None
        hit = scene.noisy_camera is None or scene.noisy_camera == k
        cam.extra_noise_dn = scene.extra_noise_dn if hit else 0.0
        if scene.failure is not None and hit:
            cam.mode = scene.failure
    rig.changed()
    m = rig.capture_and_measure()
    true_err_x_um, true_err_y_um = rig.true_errors_um()
    for cam in rig.cameras:
        cam.mode = None
        cam.extra_noise_dn = 0.0
    return SceneResult(
        scene,
        m.camera_ok,
        m.exposure,
        m.focus,
        m.err_x_um,
        m.err_y_um,
        true_err_x_um,
        true_err_y_um,
        rig.microscope.true_exposure(),
        rig.microscope.focus_score(),
        m.reason,
        ready,
    )


def evaluate(
    plant: ImplantationPlant,
    rng: np.random.Generator,
    n: int,
    *,
    ready: tuple[float, float, float] = (EXPOSURE_LO, EXPOSURE_HI, FOCUS_MIN),
    **kwargs: float,
) -> ErrorReport:
    """Measure perception over ``n`` random scenes (see :func:`random_scene` for ``kwargs``).

    Args:
        plant: The plant to measure (reset first; left in the last scene's state).
        rng: Random source of the scenes.
        n: Number of scenes.
        ready: (exposure low, exposure high, focus minimum): the spec's ``valid_when`` of the
            perception bound; errors are reported for scenes meeting it (as measured).
        **kwargs: Passed to :func:`random_scene`.

    Returns:
        The statistics.
    """
    plant.reset(seed=int(rng.integers(2**31)))
    results = tuple(
        measure_scene(plant, random_scene(rng, plant, **kwargs), ready) for _ in range(n)
    )
    valid = [r for r in results if r.vision_ready]
    abs_err_x_um = np.array([r.abs_err_um[0] for r in valid]) if valid else np.zeros(1)
    abs_err_y_um = np.array([r.abs_err_um[1] for r in valid]) if valid else np.zeros(1)
    missed = sum(1 for r in results if r.scene.failure is not None and r.camera_ok)
    return ErrorReport(
        n=n,
        n_ready=len(valid),
        max_x_um=float(abs_err_x_um.max()),
        max_y_um=float(abs_err_y_um.max()),
        p99_x_um=float(np.percentile(abs_err_x_um, 99)),
        p99_y_um=float(np.percentile(abs_err_y_um, 99)),
        missed_failures=missed,
        results=results,
    )
