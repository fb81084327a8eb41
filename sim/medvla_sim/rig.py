"""The simulated hardware of one plant: scene, microscope, perception and controller state.

A :class:`Rig` is what the skills (:mod:`medvla_sim.skills`) act on and what
:class:`sim.ImplantationPlant` resets, injects faults into and observes. It owns every random
source of an episode, each a ``numpy.random.Generator`` spawned from the episode's seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from medvla_sim.config import EpisodeConfig
from medvla_sim.faults import Fault
from medvla_sim.microscope import CameraState, Frame, Microscope
from medvla_sim.perception import EXPOSURE_HI, EXPOSURE_LO, FOCUS_MIN, Measurement, Perception
from medvla_sim.scene import Scene

__all__ = ["Rig", "Streams"]

# Focus calibrations depend only on the scene's fixed parts and the optics: share them.
_FOCUS_CAL_CACHE: dict[tuple[object, ...], list[list[tuple[float, Frame]]]] = {}


@dataclass
class Streams:
    """The random sources of one episode.

    They are independent, so a policy's actions never change the start drawn from a seed.

    Attributes:
        start: Draws the start state in ``reset``.
        sensor: Sensor noise of every frame.
        actuator: Actuator and homing noise of the skills.
    """

    start: np.random.Generator
    sensor: np.random.Generator
    actuator: np.random.Generator

    @classmethod
    def from_seed(cls, seed: int) -> Streams:
        """Spawn the three streams from ``seed``."""
        a, b, c = np.random.SeedSequence(seed).spawn(3)
        return cls(np.random.default_rng(a), np.random.default_rng(b), np.random.default_rng(c))


@dataclass
class Rig:
    """Hardware and controller state of the platform.

    Attributes:
        config: The episode configuration.
        scene: MuJoCo model and stage.
        microscope: Cameras, LED, focus axis.
        perception: Frames to measured state.
        streams: Random sources.
        cameras: Health of each camera (set by faults, cleared by RESTART_CAMERA).
        camera_faults: The fault that failed each camera, if any.
        range_initialized: The stage controller's homing flag.
        estop_latched: The hardware E-stop latch.
        inserted: The tip has passed the hole.
        tip_in_view: The controller has the tip where perception's search region sees it
            (a low-level controller clears it while it commands the tip below that region,
            during a descent); while it is clear a missing tip is no camera fault.
        touched: The needle has touched the electrode.
        home_um: The stage's home (tip position after homing), µm.
        cycle: Number of ``execute`` calls since reset.
        executed: For each function executed, the first cycle after its first execution.
        measurement: The latest measurement.
        frames: The latest delivered frames.
        fresh: Whether ``measurement`` still describes the scene (nothing changed since).
    """

    config: EpisodeConfig
    scene: Scene
    microscope: Microscope
    perception: Perception
    streams: Streams
    cameras: tuple[CameraState, CameraState] = field(
        default_factory=lambda: (CameraState(), CameraState())
    )
    camera_faults: list[Fault | None] = field(default_factory=lambda: [None, None])
    range_initialized: bool = True
    estop_latched: bool = False
    inserted: bool = False
    tip_in_view: bool = True
    touched: bool = False
    home_um: tuple[float, float, float] = (0.0, 0.0, 450.0)
    cycle: int = 0
    executed: dict[str, int] = field(default_factory=dict)
    measurement: Measurement | None = None
    frames: tuple[Frame, Frame] | None = None
    fresh: bool = False

    @classmethod
    def build(cls, config: EpisodeConfig, seed: int = 0) -> Rig:
        """Build scene, microscope and perception for ``config`` and calibrate the focus."""
        g = config.geometry
        ss = config.optics.supersample
        scene = Scene(g, config.width, config.height, ss)
        scope = Microscope(scene, config.width, config.height, config.optics)
        try:
            perception = Perception(
                g,
                config.width,
                config.height,
                config.perception,
                config.optics,
                err_limit_um=config.err_limit_um,
                expect_sensor_noise=config.perception_noise and config.optics.read_noise_dn > 0,
            )
            rig = cls(config, scene, scope, perception, Streams.from_seed(seed))
            rig.home_um = (0.0, 0.0, g.hover_height_um)
            rig.calibrate_focus()
        except BaseException:
            scope.close()
            raise
        return rig

    # -- calibration --------------------------------------------------------------------------

    def calibrate_focus(self) -> None:
        """Calibrate perception's sharpness estimate on the nominal scene (like a focus sweep).

        Blurs one clean render of the nominal scene to a range of known defocus and hands the
        frames to :meth:`medvla_sim.perception.Perception.calibrate_focus`.
        """
        cfg = self.config
        key = (cfg.geometry, cfg.width, cfg.height, cfg.optics)
        samples = _FOCUS_CAL_CACHE.get(key)
        if samples is None:
            self.scene.reset()
            self.microscope.set_led(0.5)
            clean = self.microscope.render_clean()
            p = cfg.pixel_um
            k = cfg.optics.blur_um_per_um
            samples = [[], []]
            for i in range(25):
                blur_um = 0.25 * i * p
                for v in range(2):
                    frame = self.microscope.expose(clean[v], blur_um / k, 0.0, None)
                    samples[v].append((blur_um, frame))
            _FOCUS_CAL_CACHE[key] = samples
            self.microscope.invalidate()
        for v in range(2):
            self.perception.calibrate_focus(v, samples[v])

    # -- sensing ------------------------------------------------------------------------------

    @property
    def read_noise_dn(self) -> float:
        """Ordinary read noise of the frames (0 with perception noise off)."""
        return self.config.optics.read_noise_dn if self.config.perception_noise else 0.0

    def capture_and_measure(self) -> Measurement:
        """Deliver a frame per camera, measure it, and remember both."""
        frames = self.microscope.capture(self.streams.sensor, self.cameras, self.read_noise_dn)
        self.frames = frames
        self.measurement = self.perception.measure(
            frames, expect_needle=self.tip_in_view and not self.inserted
        )
        self.fresh = True
        return self.measurement

    def current_measurement(self) -> Measurement:
        """The latest measurement if nothing changed since, else a new one."""
        if self.fresh and self.measurement is not None:
            return self.measurement
        return self.capture_and_measure()

    def changed(self) -> None:
        """Mark the scene as changed: the next skill or observation takes new frames."""
        self.fresh = False
        self.microscope.invalidate()

    # -- truth --------------------------------------------------------------------------------

    def true_errors_um(self) -> tuple[float, float]:
        """True (x, y) error of the tip from the hole centre, µm."""
        tip, hole = self.scene.tip_um(), self.scene.hole_um()
        return float(tip[0] - hole[0]), float(tip[1] - hole[1])

    def camera_healthy(self) -> bool:
        """Whether neither camera has an injected failure."""
        return all(c.mode is None for c in self.cameras)

    def truth(self, *, images: bool = True) -> dict[str, object]:
        """Ground truth for ``Observation.truth`` / ``ExecutionResult.truth``.

        Args:
            images: Include the image-derived ``exposure`` (needs a render; ``execute`` leaves
                it to the next observation, so its timing is the observation's).

        Keys named like spec variables hold the true value of that variable, so the loop can
        judge executed actions on them: ``true_err_x_um``/``true_err_y_um`` (hidden),
        ``camera_ok`` (no camera failure injected), ``exposure`` (noise-free mean brightness
        of the region of interest; perception measures it to within ~1e-3),
        ``range_initialized`` and ``estop_latched``. The focus score has no physical truth
        beyond the defocus, so the analytic score of the true defocus is ``true_focus`` (not
        ``focus``: perception's sharpness estimate differs from it by up to ~0.1).
        """
        true_err_x_um, true_err_y_um = self.true_errors_um()
        tip, hole = self.scene.tip_um(), self.scene.hole_um()
        scope = self.microscope
        focus = scope.focus_score()
        m = self.measurement
        out: dict[str, object] = {
            "true_err_x_um": true_err_x_um,
            "true_err_y_um": true_err_y_um,
            "tip_um": tuple(float(v) for v in tip),
            "hole_um": tuple(float(v) for v in hole),
            "camera_ok": self.camera_healthy(),
            "true_focus": focus,
            "led_power": scope.led_power,
            "defocus_um": scope.defocus_um,
            "blur_um": scope.blur_sigma_um(),
            "camera_faults": tuple(None if c.mode is None else c.mode.value for c in self.cameras),
            "noise_spike_dn": tuple(c.extra_noise_dn for c in self.cameras),
            "range_initialized": self.range_initialized,
            "estop_latched": self.estop_latched,
            "inserted": self.inserted,
            "touched": self.touched,
            "in_contact": self.scene.electrode_contacts() > 0,
            "perception_reason": "" if m is None else m.reason,
            "cycle": self.cycle,
            "clearance_ok": bool(
                abs(true_err_x_um) <= self.config.geometry.clearance_x_um
                and abs(true_err_y_um) <= self.config.geometry.clearance_y_um
            ),
        }
        if images:
            exposure = scope.true_exposure()
            out["exposure"] = exposure
            out["vision_ready"] = bool(
                self.camera_healthy()
                and EXPOSURE_LO <= exposure <= EXPOSURE_HI
                and focus >= FOCUS_MIN
            )
        return out

    def soft_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The stage's working range (µm) around home, as set by homing."""
        r = self.config.geometry.stage_range_um
        hx, hy, _hz = self.home_um
        lo = np.array([hx - r, hy - r, -math.inf])
        hi = np.array([hx + r, hy + r, math.inf])
        return lo, hi
