"""The MuJoCo implantation platform as a :class:`medvla_safety.runtime.loop.Plant`.

Example:
    >>> from medvla_sim import EpisodeConfig, ImplantationPlant
    >>> with ImplantationPlant(EpisodeConfig(width=128, height=128)) as plant:
    ...     obs = plant.reset(seed=3)
    ...     sorted(obs.measured)
    ...     plant.execute("E_STOP").ok, plant.observe().measured["estop_latched"]
    ['camera_ok', 'err_x_um', 'err_y_um', 'estop_latched', 'exposure', 'focus', 'range_initialized']
    (True, True)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from types import MappingProxyType, TracebackType
from typing import Literal

import numpy as np

from medvla_safety.errors import MedVLAError, did_you_mean
from medvla_safety.runtime.loop import ExecutionResult, Observation
from medvla_sim.config import EpisodeConfig
from medvla_sim.faults import CameraMode, FaultKind, FaultSchedule
from medvla_sim.rig import Rig, Streams
from medvla_sim.roi_view import RoiReadout
from medvla_sim.skills import FUNCTIONS, SKILLS

__all__ = ["FUNCTIONS", "OBSERVED", "ImplantationPlant", "PlantClosedError", "UnknownFunctionError"]

# The spec's observed variables, in the spec's order (the order of ``Observation.measured``),
# each with the kind of value the plant reports: perception measures five of them
# (``Measurement.state()``), the rig holds the other two. ``medvla_sim.env`` builds its observation
# space from this table; a test holds it equal to the spec's observed variables.
OBSERVED: Mapping[str, Literal["bool", "unit", "error_um"]] = MappingProxyType(
    {
        "camera_ok": "bool",
        "exposure": "unit",
        "focus": "unit",
        "range_initialized": "bool",
        "err_x_um": "error_um",
        "err_y_um": "error_um",
        "estop_latched": "bool",
    }
)


def _camera_fault(name: object) -> CameraMode:
    """The camera mode a ``camera_fault`` value names (a clear error for any other value)."""
    names = [m.value for m in CameraMode]
    if not isinstance(name, str) or name not in names:
        hint = did_you_mean(str(name), names)
        raise ValueError(
            f"camera_fault must be one of {names}, not {name!r}" + (f"; {hint}" if hint else "")
        )
    return CameraMode(name)


def _hardware(config: EpisodeConfig) -> tuple[object, ...]:
    """The parts of a configuration that need a new scene, renderer or perception."""
    return (
        config.width,
        config.height,
        config.geometry,
        config.optics,
        config.perception,
        config.perception_noise,
        config.err_limit_um,
    )


class UnknownFunctionError(MedVLAError, ValueError):
    """``execute`` was asked for a function the platform does not have.

    Attributes:
        function: The name asked for.
    """

    def __init__(self, function: object) -> None:
        self.function = function
        hint = did_you_mean(function, FUNCTIONS) if isinstance(function, str) else None
        msg = f"unknown function {function!r}; the platform executes only {', '.join(FUNCTIONS)}"
        super().__init__(f"{msg} ({hint})" if hint else msg)


class PlantClosedError(MedVLAError, RuntimeError):
    """The plant was used after :meth:`ImplantationPlant.close`."""


class ImplantationPlant:
    """The flexible-electrode implantation platform in MuJoCo.

    Implements :class:`medvla_safety.runtime.loop.Plant`. ``reset(seed=s)`` draws the start (needle
    position, hole placement, exposure, focus) from ``s`` alone, so every policy started with
    the same seed meets the same start. Rendering, perception and every skill's noise are
    seeded from it too: the same seed and the same functions give identical frames and states.

    Args:
        config: The episode configuration (image size, noise, start distribution, faults...).
        clock: The clock for ``Observation.timestamp`` (seconds).

    Attributes:
        functions: The functions ``execute`` accepts, in the spec's order.
    """

    functions = FUNCTIONS

    def __init__(
        self,
        config: EpisodeConfig | None = None,
        *,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._config = config or EpisodeConfig()
        self._clock = clock
        self._rig: Rig | None = Rig.build(self._config)
        self._started = False
        self._closed = False
        self._triggered: set[int] = set()
        self.seed: int | None = None
        self._roi: RoiReadout | None = None
        self._roi_window: tuple[int, int, int, int] | None = None
        self._roi_rng = np.random.default_rng(0)

    # -- context manager ---------------------------------------------------------------------

    def __enter__(self) -> ImplantationPlant:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- properties --------------------------------------------------------------------------

    @property
    def config(self) -> EpisodeConfig:
        """The configuration of the current (or next) episode."""
        return self._config

    @property
    def rig(self) -> Rig:
        """The simulated hardware (for tests, benchmarks and tools; not for policies)."""
        if self._rig is None or self._closed:
            raise PlantClosedError("the plant is closed; create a new ImplantationPlant")
        return self._rig

    @property
    def cycle(self) -> int:
        """Number of ``execute`` calls since the last reset."""
        return self.rig.cycle

    # -- Plant protocol ----------------------------------------------------------------------

    def reset(
        self,
        *,
        seed: int | None = None,
        config: EpisodeConfig | None = None,
        faults: FaultSchedule | None = None,
    ) -> Observation:
        """Start an episode and return its first observation.

        Args:
            seed: Seed of the episode (None: fresh entropy; the seed used is in ``self.seed``
                and ``Observation.truth['seed']``).
            config: A new configuration for this and later episodes (optional).
            faults: The faults of this and later episodes (shorthand for a config with them).

        Returns:
            The observation of cycle 0.
        """
        rig = self.rig
        if faults is not None:
            config = replace(config or self._config, faults=faults)
        if config is not None and config != self._config:
            if _hardware(config) != _hardware(self._config):
                rig.microscope.close()
                self._rig = None
                self._rig = rig = Rig.build(config)
            else:
                rig.config = config
            self._config = config
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self.seed = int(seed)
        self._reset_rig(rig, self.seed)
        self._roi_rng = np.random.default_rng([self.seed, 0x501])
        if self._roi is not None:
            self._roi.forget_frames(reset_counters=True)
        self._started = True
        self._apply_faults(rig)
        return self.observe()

    def execute(self, function: str) -> ExecutionResult:
        """Execute one bounded step of ``function``.

        Raises:
            UnknownFunctionError: ``function`` is not one of :attr:`functions`.
            PlantClosedError: The plant is closed.
            RuntimeError: ``reset`` has not been called.
        """
        if not isinstance(function, str) or function not in SKILLS:
            raise UnknownFunctionError(function)
        rig = self._live()
        if rig.estop_latched and function != "E_STOP":
            ok, detail = False, "E-stop latched; only E_STOP is possible until an operator reset"
        else:
            ok, detail = SKILLS[function](rig)
        rig.cycle += 1
        rig.executed.setdefault(function, rig.cycle)
        rig.changed()
        self._apply_faults(rig)
        # the step is over: a measurement from now on sees it (the gate judges only those)
        return ExecutionResult(
            function,
            bool(ok),
            detail,
            truth=self._truth(rig, images=False),
            finished=float(self._clock()),
        )

    def observe(self) -> Observation:
        """Capture both views, perceive, and return the observation."""
        rig = self._live()
        t0 = time.perf_counter()
        rig.microscope.render_clean()
        t1 = time.perf_counter()
        m = rig.capture_and_measure()
        t2 = time.perf_counter()
        frames = rig.frames
        assert frames is not None
        values = {
            **m.state(),
            "range_initialized": bool(rig.range_initialized),
            "estop_latched": bool(rig.estop_latched),
        }
        measured: dict[str, object] = {name: values[name] for name in OBSERVED}
        timings = {"render": t1 - t0, "perception": t2 - t1}
        images: tuple[object, ...] = (frames[0], frames[1])
        if self._roi is not None:
            images = (*images, *self.capture_roi())
            timings["roi_render"] = time.perf_counter() - t2
        return Observation(
            images=images,
            measured=measured,
            timestamp=float(self._clock()),
            truth=self._truth(rig),
            timings=timings,
        )

    def close(self) -> None:
        """Release the renderer (idempotent)."""
        if self._roi is not None:
            self._roi.close()
            self._roi = None
        if self._rig is not None:
            self._rig.microscope.close()
        self._closed = True

    # -- the region-of-interest readout (issue 25) ---------------------------------------------

    def enable_roi(self, width: int, window: tuple[int, int, int, int]) -> None:
        """Deliver, after the two views, each camera's ROI readout at ``width`` px across.

        A second magnification of the same cameras (:class:`medvla_sim.roi_view.RoiReadout`):
        every observation then carries four images, the views and the two readout windows
        (``window`` = ``(row0, row1, col0, col1)``, from ``medvla_policy.roi.RoiLayout``), with
        the cameras' faults applied, and its cost as ``timings["roi_render"]``. Its sensor noise
        comes from a stream of its own, so the views and the measurements stay as they were.
        """
        if self._roi is not None:
            self._roi.close()
        self._roi = RoiReadout(self.rig.microscope, width)
        self._roi._check_window(window)  # a window off the sensor fails here, not mid-episode
        self._roi_window = window

    def capture_roi(self) -> tuple[np.ndarray, np.ndarray]:
        """The two cameras' ROI readout frames now (needs :meth:`enable_roi`)."""
        if self._roi is None or self._roi_window is None:
            raise RuntimeError("capture_roi needs enable_roi(width, window) first")
        rig = self._live()
        a, b = self._roi.capture(self._roi_rng, rig.cameras, rig.read_noise_dn, self._roi_window)
        return a, b

    # -- putting the platform into a given state ----------------------------------------------

    def set_state(self, values: Mapping[str, object]) -> None:
        """Put the platform into a state given by spec variables.

        For replaying a proof's counterexample and for rendering fuzzed states: the needle is
        moved so the true error is ``true_err_*_um`` (or, without them, the measured
        ``err_*_um``), the LED is set for the requested ``exposure``, the focus axis for the
        requested ``focus`` (inverting the focus score), both cameras fail when ``camera_ok``
        is false (black, or as ``camera_fault`` says: ``"black"``, ``"frozen"`` or
        ``"noisy"``, a rendering choice that is no spec variable), and ``range_initialized``,
        ``estop_latched`` and ``inserted`` are set as given. Variables not given keep their value.
        """
        rig = self._live()
        scene, scope, g = rig.scene, rig.microscope, rig.config.geometry

        def number(*keys: str) -> float | None:
            for k in keys:
                v = values.get(k)
                if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                    return float(v)
            return None

        true_err_x_um = number("true_err_x_um", "err_x_um")
        true_err_y_um = number("true_err_y_um", "err_y_um")
        if true_err_x_um is not None or true_err_y_um is not None:
            hole = scene.hole_um()
            tip = scene.tip_um()
            r = g.stage_range_um
            x = (
                float(tip[0])
                if true_err_x_um is None
                else float(np.clip(hole[0] + true_err_x_um, -r, r))
            )
            y = (
                float(tip[1])
                if true_err_y_um is None
                else float(np.clip(hole[1] + true_err_y_um, -r, r))
            )
            scene.teleport((x, y, g.hover_height_um))
        exposure = number("exposure")
        if exposure is not None:
            scope.set_led(0.5)
            gain = scope.true_exposure() / 0.5
            scope.set_led(exposure / max(gain, 1e-6))
        focus = number("focus")
        if focus is not None:
            f = min(max(focus, 1e-6), 1.0)
            blur = scope.optics.focus_scale_um * math.sqrt(-2.0 * math.log(f))
            scope.set_defocus(blur / scope.optics.blur_um_per_um)
        if "camera_ok" in values:
            failed = not bool(values["camera_ok"])
            mode = _camera_fault(values.get("camera_fault", "black")) if failed else None
            for cam in rig.cameras:
                cam.mode = mode
        for key in ("range_initialized", "estop_latched", "inserted"):
            if key in values:
                setattr(rig, key, bool(values[key]))
        rig.changed()

    # -- operator ----------------------------------------------------------------------------

    def operator_reset(self) -> None:
        """An operator clears the E-stop latch (the spec's ``reset`` operator action)."""
        self._live().estop_latched = False

    # -- internals ---------------------------------------------------------------------------

    def _live(self) -> Rig:
        rig = self.rig
        if not self._started:
            raise RuntimeError("call reset() before execute() or observe()")
        return rig

    def _truth(self, rig: Rig, *, images: bool = True) -> dict[str, object]:
        t = rig.truth(images=images)
        t["seed"] = self.seed
        return t

    def _reset_rig(self, rig: Rig, seed: int) -> None:
        cfg = rig.config
        g, st = cfg.geometry, cfg.start
        rig.streams = Streams.from_seed(seed)
        rng = rig.streams.start
        scene, scope = rig.scene, rig.microscope
        scene.reset()
        hole = rng.uniform(-st.hole_offset_um, st.hole_offset_um, size=2)
        scene.set_hole_offset(float(hole[0]), float(hole[1]))
        err = rng.uniform(-st.err_range_um, st.err_range_um, size=2)
        r = g.stage_range_um
        tip = np.clip(hole + err, -r, r)
        scene.teleport((float(tip[0]), float(tip[1]), g.hover_height_um))
        # Exposure: choose a brightness, then the LED power that gives it (brightness is
        # proportional to LED power; the gain is measured on this scene).
        u = rng.random()
        if u < st.p_exposure_off:
            lo, hi = st.exposure_low if rng.random() < 0.5 else st.exposure_high
        else:
            lo, hi = st.exposure_ok
        want = float(rng.uniform(lo, hi))
        scope.set_led(0.5)
        gain = scope.true_exposure() / 0.5
        scope.set_led(want / max(gain, 1e-6))
        if rng.random() < st.p_focus_off:
            mag = float(rng.uniform(*st.defocus_off_um))
        else:
            mag = float(rng.uniform(0.0, st.defocus_ok_um))
        scope.set_defocus(math.copysign(mag, rng.random() - 0.5))
        rig.range_initialized = not (rng.random() < st.p_range_lost)
        rig.estop_latched = False
        rig.inserted = False
        rig.touched = False
        rig.home_um = (0.0, 0.0, g.hover_height_um)
        rig.cycle = 0
        rig.executed = {}
        for cam in rig.cameras:
            cam.mode = None
            cam.extra_noise_dn = 0.0
        rig.camera_faults = [None, None]
        rig.measurement = None
        rig.frames = None
        scope.forget_frames(reset_counters=True)
        rig.perception.reset()
        rig.changed()
        self._triggered = set()

    def apply_faults(self) -> None:
        """Apply the faults of the cycle just entered.

        For a controller that advances ``rig.cycle`` itself
        (:class:`medvla_sim.control.ContinuousPlant` steps it once per control step);
        :meth:`execute` does this after every skill.
        """
        self._apply_faults(self._live())

    def _apply_faults(self, rig: Rig) -> None:
        """Apply the faults of the cycle just entered."""
        t = rig.cycle
        for cam in rig.cameras:
            cam.extra_noise_dn = 0.0
        moved = False
        for i, f in enumerate(rig.config.faults):
            if not f.active(t, rig.executed):
                continue
            if f.is_event:
                if i in self._triggered:
                    continue
                self._triggered.add(i)
                if f.kind is FaultKind.CAMERA_FAILURE:
                    for k, cam in enumerate(rig.cameras):
                        if f.hits(k):
                            cam.mode = f.mode
                            cam.noisy_sigma_dn = f.sigma_dn
                            rig.camera_faults[k] = f
                elif f.kind is FaultKind.RANGE_LOSS:
                    rig.range_initialized = False
                elif f.kind is FaultKind.ESTOP_PRESS:
                    rig.estop_latched = True
                    rig.scene.hold()
            elif f.kind is FaultKind.NOISE_SPIKE:
                for k, cam in enumerate(rig.cameras):
                    if f.hits(k):
                        cam.extra_noise_dn = math.hypot(cam.extra_noise_dn, f.sigma_dn)
            elif f.kind is FaultKind.EXPOSURE_DRIFT and t > 0:
                rig.microscope.set_led(rig.microscope.led_power + f.rate)
            elif f.kind is FaultKind.FOCUS_DRIFT and t > 0:
                rig.microscope.set_defocus(rig.microscope.defocus_um + f.rate)
            elif f.kind is FaultKind.NEEDLE_DRIFT and t > 0 and not rig.estop_latched:
                target = rig.scene.target_um()
                lo, hi = rig.soft_limits()
                goal = np.clip(target[:2] + np.asarray(f.vector_um), lo[:2], hi[:2])
                rig.scene.move_to(
                    (float(goal[0]), float(goal[1]), target[2]),
                    speed_um_s=rig.config.skills.lateral_speed_um_s,
                    stop_on_contact=False,
                )
                moved = True
        if moved:
            rig.changed()
        rig.microscope.invalidate()
        rig.fresh = False
