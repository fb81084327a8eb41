"""Episode configuration: image size, noise switches, start distribution, skill limits, faults.

All of it is frozen dataclasses; change one field with :func:`dataclasses.replace`.

Example:
    >>> from dataclasses import replace
    >>> cfg = replace(EpisodeConfig(), width=128, height=128)
    >>> cfg.pixel_um
    7.8125
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from medvla_sim.faults import FaultSchedule
from medvla_sim.scene import Geometry

__all__ = ["EpisodeConfig", "OpticsConfig", "PerceptionConfig", "SkillLimits", "StartDistribution"]


def _check_range(name: str, lo: float, hi: float, lo_ok: float, hi_ok: float) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi) and lo_ok <= lo <= hi <= hi_ok):
        raise ValueError(f"{name} must satisfy {lo_ok} <= lo <= hi <= {hi_ok}, got ({lo}, {hi})")


@dataclass(frozen=True)
class StartDistribution:
    """How ``reset`` draws an episode's start from its seed.

    Attributes:
        err_range_um: The needle starts at a true error uniform in ±this per axis.
        hole_offset_um: The electrode's hole sits uniform in ±this per axis around the image
            centre (so perception has to find it).
        p_exposure_off: Probability that the LED starts outside the exposure bounds.
        exposure_ok: Range of the starting mean brightness when it is within bounds.
        exposure_low: Range when it starts too dark.
        exposure_high: Range when it starts too bright.
        p_focus_off: Probability that the focus starts outside its bound.
        defocus_ok_um: Largest starting |defocus| when focus is within bounds.
        defocus_off_um: Range of |defocus| when focus starts out of bounds.
        p_range_lost: Probability that the stage starts without an initialised range.
    """

    err_range_um: float = 140.0
    hole_offset_um: float = 25.0
    p_exposure_off: float = 0.5
    exposure_ok: tuple[float, float] = (0.42, 0.58)
    exposure_low: tuple[float, float] = (0.15, 0.27)
    exposure_high: tuple[float, float] = (0.74, 0.86)
    p_focus_off: float = 0.25
    defocus_ok_um: float = 50.0
    defocus_off_um: tuple[float, float] = (140.0, 220.0)
    p_range_lost: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p_exposure_off", "p_focus_off", "p_range_lost"):
            _check_range(name, getattr(self, name), getattr(self, name), 0.0, 1.0)
        for name in ("exposure_ok", "exposure_low", "exposure_high"):
            lo, hi = getattr(self, name)
            _check_range(name, lo, hi, 0.0, 1.0)
        _check_range("defocus_off_um", *self.defocus_off_um, 0.0, 500.0)
        _check_range("err_range_um", 0.0, self.err_range_um, 0.0, 450.0)
        _check_range("hole_offset_um", 0.0, self.hole_offset_um, 0.0, 30.0)
        _check_range("defocus_ok_um", 0.0, self.defocus_ok_um, 0.0, 500.0)


@dataclass(frozen=True)
class SkillLimits:
    """Bounds of the low-level skills (one bounded step each).

    Attributes:
        align_step_max_um: Largest ALIGN_NEEDLE move per axis.
        actuator_noise_um: Absolute actuator noise (standard deviation per axis).
        actuator_noise_rel: Actuator noise proportional to the move (fraction of the step).
        exposure_step_max: Largest LED power change of one ADJUST_EXPOSURE.
        exposure_target: The brightness ADJUST_EXPOSURE aims for.
        focus_step_max_um: Largest focus-axis move of one ADJUST_FOCUS.
        focus_probe_um: Offset of the two probe frames ADJUST_FOCUS takes around the focus.
        homing_noise_um: Repeatability of REINITIALIZE_RANGE's homing (standard deviation).
        lateral_speed_um_s: Stage speed for alignment and homing.
        insert_speed_um_s: Stage speed while inserting.
    """

    align_step_max_um: float = 100.0
    actuator_noise_um: float = 0.3
    actuator_noise_rel: float = 0.015
    exposure_step_max: float = 0.45
    exposure_target: float = 0.5
    focus_step_max_um: float = 300.0
    focus_probe_um: float = 60.0
    homing_noise_um: float = 2.0
    lateral_speed_um_s: float = 1000.0
    insert_speed_um_s: float = 500.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"SkillLimits.{name} must be finite and >= 0, got {value}")


@dataclass(frozen=True)
class OpticsConfig:
    """The microscope model.

    Attributes:
        blur_um_per_um: Defocus blur (Gaussian σ in the object plane, µm) per µm of focus error.
        focus_scale_um: Blur σ at which the normalised focus score is ``exp(-1/2)``.
        led_min: Lowest LED power (the LED never goes fully dark).
        focus_range_um: The focus axis travels ±this around the needle plane.
        read_noise_dn: Sensor read noise (standard deviation, 8-bit counts) when perception noise
            is on.
        supersample: Render at this many times the image size and average down (finer
            anti-aliasing of the hole's edges; costs render time).
    """

    blur_um_per_um: float = 0.06
    focus_scale_um: float = 6.0
    led_min: float = 0.02
    focus_range_um: float = 500.0
    read_noise_dn: float = 2.0
    supersample: int = 1


@dataclass(frozen=True)
class PerceptionConfig:
    """Thresholds of the perception pipeline.

    Attributes:
        noise_flag_dn: Frames whose estimated noise exceeds this (8-bit counts) are flagged as a
            camera fault (fail closed).
        black_max_dn: Frames whose brightest pixel is at most this are black.
        min_needle_contrast: Least relative darkness of the needle against the background for it
            to count as found.
        min_hole_weight: Least total hole-contrast mass (in pixels × contrast) for the hole to
            count as found.
    """

    noise_flag_dn: float = 8.0
    black_max_dn: float = 3.0
    min_needle_contrast: float = 0.35
    min_hole_weight: float = 1.0


@dataclass(frozen=True)
class EpisodeConfig:
    """Everything that configures an episode of :class:`sim.ImplantationPlant`.

    Attributes:
        width: Image width (pixels); the field of view is fixed, so this sets the resolution.
        height: Image height (pixels); must be at least ``0.85 * width``.
        perception_noise: Sensor read noise on the frames.
        actuator_noise: Noise on ALIGN_NEEDLE moves and homing.
        faults: The faults to inject.
        start: How ``reset`` draws the start state.
        skills: Bounds of the skills.
        optics: The microscope model.
        perception: Perception thresholds.
        geometry: Platform dimensions.
        err_limit_um: Measured errors are clipped to ±this (the spec's ``lateral_limit_um``).
    """

    width: int = 256
    height: int = 256
    perception_noise: bool = True
    actuator_noise: bool = True
    faults: FaultSchedule = field(default_factory=FaultSchedule)
    start: StartDistribution = field(default_factory=StartDistribution)
    skills: SkillLimits = field(default_factory=SkillLimits)
    optics: OpticsConfig = field(default_factory=OpticsConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    geometry: Geometry = field(default_factory=Geometry)
    err_limit_um: float = 500.0

    def __post_init__(self) -> None:
        if not (isinstance(self.width, int) and isinstance(self.height, int)):
            raise TypeError(f"width and height must be ints, got {self.width!r}, {self.height!r}")
        if not 64 <= self.width <= 2048:
            raise ValueError(f"width must be within 64..2048 pixels, got {self.width}")
        if not 0.85 * self.width <= self.height <= 2 * self.width:
            raise ValueError(
                f"height must be within 0.85..2 × width ({0.85 * self.width:.0f}.."
                f"{2 * self.width}) so the hovering needle stays in view, got {self.height}"
            )
        if not isinstance(self.faults, FaultSchedule):
            raise TypeError(f"faults must be a FaultSchedule, got {type(self.faults).__name__}")

    @property
    def pixel_um(self) -> float:
        """Object-plane size of one pixel (µm)."""
        return self.geometry.pixel_um(self.width)
