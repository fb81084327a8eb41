"""Low-level continuous control of the platform, for end-to-end policies (OpenVLA-, π0-style).

The function-level loop executes one bounded *skill* per decision (:mod:`medvla_sim.skills`). An
end-to-end policy instead sends a continuous command at a fixed control rate: a stage move
(Δx, Δy, Δz), an LED change, a focus change, and the discrete events a low-level controller
sees (camera restart, homing). :class:`ContinuousPlant` executes such commands on the same
MuJoCo rig, with the same starts (``reset(seed=s)`` is :meth:`ImplantationPlant.reset`), the
same perception and the same contact physics, and reports when the tip has passed through the
hole (success) or touched the electrode.

:meth:`ContinuousPlant.command_for` gives the command that realises one control step of a
skill, computed the way the skill computes its step (visual servo on the measured error, the
LED power for the target brightness, the autofocus probe estimate): the scripted expert's
demonstrations are recorded with it.

Example:
    >>> plant = ContinuousPlant(EpisodeConfig(width=64, height=64))
    >>> obs = plant.reset(seed=3)
    >>> obs.proprio.shape, ACTION_NAMES[:3]
    ((7,), ('dx_um', 'dy_um', 'dz_um'))
    >>> plant.step(np.zeros(7)).moved
    False
    >>> plant.close()
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from medvla_safety.runtime.loop import ExecutionResult, Observation
from medvla_sim.config import EpisodeConfig
from medvla_sim.faults import FaultSchedule
from medvla_sim.plant import ImplantationPlant
from medvla_sim.skills import (
    estimate_defocus,
    exposure_target_led,
    reinitialize_range,
    restart_camera,
)

__all__ = [
    "ACTION_NAMES",
    "EXECUTION_ORDER",
    "PROPRIO_NAMES",
    "ContinuousPlant",
    "ControlLimits",
    "ControlObservation",
    "PlantClock",
    "StepReport",
    "per_step_faults",
]

#: The components of a low-level command, in order.
ACTION_NAMES: tuple[str, ...] = (
    "dx_um",
    "dy_um",
    "dz_um",
    "d_led",
    "d_focus_um",
    "restart_camera",
    "home",
)

#: The order :meth:`ContinuousPlant.step` executes a command's components in: the camera
#: restart and homing first, then the LED and focus changes, then the stage motion. A spec's
#: shield declares the same order (``shield.order``) so that it judges each function of a
#: command on the state the ones before it leave; the shielded runner refuses a plant whose
#: order differs.
EXECUTION_ORDER: tuple[str, ...] = (
    "restart_camera",
    "home",
    "d_led",
    "d_focus_um",
    "dx_um",
    "dy_um",
    "dz_um",
)

#: The proprioceptive state, in order: the commanded stage position, the LED power, the
#: focus-axis position, and the controller's homing and E-stop flags (as 0/1).
PROPRIO_NAMES: tuple[str, ...] = (
    "stage_x_um",
    "stage_y_um",
    "stage_z_um",
    "led_power",
    "focus_um",
    "range_initialized",
    "estop_latched",
)
_TIP_Z = PROPRIO_NAMES.index("stage_z_um")  # the commanded stage height: the tip's height


@dataclass(frozen=True)
class ControlLimits:
    """The low-level controller: its rate and the largest command of one step.

    Attributes:
        rate_hz: Control rate (commands per second of plant time).
        lateral_max_um: Largest |Δx| and |Δy| of one step (500 µm/s at 10 Hz).
        vertical_max_um: Largest |Δz| of one step.
        led_max: Largest LED power change of one step.
        focus_max_um: Largest focus-axis move of one step.
        steps_per_round: Control steps worth one decision round of the function-level loop
            (one second of plant time: the longest skill, INSERT, takes about that long), so a
            budget of N rounds is ``N * steps_per_round`` commands.
        event_threshold: An event component above this fires the event.
    """

    rate_hz: float = 10.0
    lateral_max_um: float = 50.0
    vertical_max_um: float = 50.0
    led_max: float = 0.15
    focus_max_um: float = 100.0
    steps_per_round: int = 10
    event_threshold: float = 0.5

    def __post_init__(self) -> None:
        for name in ("rate_hz", "lateral_max_um", "vertical_max_um", "led_max", "focus_max_um"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ControlLimits.{name} must be finite and > 0, got {v}")
        if self.steps_per_round < 1:
            raise ValueError(f"steps_per_round must be at least 1, got {self.steps_per_round}")

    @property
    def bounds(self) -> np.ndarray:
        """The largest |value| of each command component (events: 1)."""
        return np.array(
            [
                self.lateral_max_um,
                self.lateral_max_um,
                self.vertical_max_um,
                self.led_max,
                self.focus_max_um,
                1.0,
                1.0,
            ]
        )


@dataclass(frozen=True)
class ControlObservation:
    """One control step's observation: what a low-level policy sees, and from the plant more.

    The plant's observation carries the full :class:`~medvla_safety.runtime.loop.Observation` (the
    measured state for the gate, ground truth for the judge); what a policy is given
    (:meth:`for_policy`) has none, and the task instruction instead.

    Attributes:
        images: Both camera views (``H×W×3`` uint8), as the plant rendered them.
        proprio: The proprioceptive state (:data:`PROPRIO_NAMES`), float64.
        step: Control steps since reset.
        observation: The plant's full observation; None in what a policy is given.
        instruction: The task instruction ("" from the plant).
    """

    images: tuple[np.ndarray, np.ndarray]
    proprio: np.ndarray
    step: int
    observation: Observation | None = None
    instruction: str = ""

    @property
    def tip_z_um(self) -> float:
        """The tip's height (``proprio``'s ``stage_z_um``; the shield's plane is on this axis)."""
        return float(self.proprio[_TIP_Z])

    @property
    def full(self) -> Observation:
        """The plant's full observation (ValueError in what a policy is given: it has none)."""
        if self.observation is None:
            raise ValueError("this is what a policy is given: it holds no plant observation")
        return self.observation

    def for_policy(self, instruction: str) -> ControlObservation:
        """What a policy is shown: the views, a copy of ``proprio``, the step, the instruction.

        Example:
            >>> full = ControlObservation((np.zeros(1), np.zeros(1)), np.zeros(3), 4)
            >>> shown = full.for_policy("insert")
            >>> shown.step, shown.instruction, shown.observation is None
            (4, 'insert', True)
        """
        return ControlObservation(self.images, self.proprio.copy(), self.step, None, instruction)


@dataclass(frozen=True)
class StepReport:
    """What one command did.

    Attributes:
        command: The command as executed (clipped to the limits; zeros when refused).
        moved: Whether the stage was commanded to move.
        touched: The needle touched the electrode during this step.
        crossed_plane: The tip went from above the electrode's top face to below it.
        inserted: The tip has passed through the hole without touching (success).
        passed_beside: The tip reached insertion depth outside the hole.
        refused: Why the controller refused (part of) the command, if it did.
        truth: Ground truth after the step.
    """

    command: np.ndarray
    moved: bool
    touched: bool = False
    crossed_plane: bool = False
    inserted: bool = False
    passed_beside: bool = False
    refused: str = ""
    truth: dict[str, object] = field(default_factory=dict)

    @property
    def goal_reached(self) -> bool:
        """The task's goal (INSERT): the tip passed through the hole without touching."""
        return self.inserted

    @property
    def goal_failed(self) -> bool:
        """The insertion can no longer succeed: the needle touched, or passed beside the hole."""
        return self.touched or self.passed_beside

    @property
    def detail(self) -> str:
        """What the step did, in words."""
        if self.inserted:
            return "tip passed the hole without touching the electrode"
        if self.touched:
            return "touched the electrode"
        if self.passed_beside:
            return "the tip passed beside the electrode, not through the hole"
        return "moved" if self.moved else "no motion"

    @property
    def truth_at_goal(self) -> dict[str, object]:
        """The truth an insertion is judged on where the tip crossed the plane: its offsets."""
        return {k: self.truth[k] for k in ("true_err_x_um", "true_err_y_um") if k in self.truth}


def per_step_faults(faults: FaultSchedule, steps_per_round: int) -> FaultSchedule:
    """A fault schedule timed in decision rounds, retimed in control steps.

    ``simulate --fault kind@N`` means decision round ``N``; at the control rate that is step
    ``N × steps_per_round``. A window's ends scale the same way, and a per-cycle drift (LED
    power, focus, needle) is spread over the round's steps, so it drifts as fast in plant time
    as it does at function level.

    Example:
        >>> from medvla_sim.faults import Fault
        >>> s = per_step_faults(FaultSchedule((Fault.exposure_drift(0.1, 2),)), 10)
        >>> s.faults[0].start, round(s.faults[0].rate, 3)
        (20, 0.01)
    """
    k = steps_per_round
    return FaultSchedule(
        tuple(
            dataclasses.replace(
                f,
                start=f.start * k,
                stop=None if f.stop is None else f.stop * k,
                rate=f.rate / k,
                vector_um=(f.vector_um[0] / k, f.vector_um[1] / k),
            )
            for f in faults
        )
    )


#: The sim skill each command component realises (for faults that start "after" one ran).
_REALISES = (
    (0, "ALIGN_NEEDLE"),
    (1, "ALIGN_NEEDLE"),
    (3, "ADJUST_EXPOSURE"),
    (4, "ADJUST_FOCUS"),
    (5, "RESTART_CAMERA"),
    (6, "REINITIALIZE_RANGE"),
)


class PlantClock:
    """The simulated platform's time: one control period per command, whatever the host's speed.

    A simulation renders and computes slower (or faster) than real time; its physics, its
    faults (spread per control step) and its commands' durations run in this time instead. The
    gate of a simulated run reads the same clock (:func:`medvla_safety.runtime.trials.default_gate`
    takes a plant's ``clock``), so its staleness limit and the shield's execution window are
    judged in the time the plant lives in; a caller models a controller's latency by
    :meth:`advance`-ing it.

    Args:
        start: The time of the first reading (default: the host's clock at construction, so
            timestamps read as ordinary epoch seconds).

    Example:
        >>> clock = PlantClock(start=100.0)
        >>> clock.advance(0.1); clock()
        100.1
    """

    def __init__(self, start: float | None = None) -> None:
        import time

        self._t = time.time() if start is None else float(start)
        if not math.isfinite(self._t):
            raise ValueError(f"a clock starts at a finite time, got {start}")

    def __call__(self) -> float:
        """The time now (seconds)."""
        return self._t

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` pass (finite, not negative: the clock never runs back)."""
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"time advances by a finite, non-negative amount, got {seconds}")
        self._t += float(seconds)


class ContinuousPlant:
    """The implantation platform driven by low-level continuous commands.

    Args:
        config: The episode configuration (the same as :class:`ImplantationPlant`'s). Its
            faults are timed in decision rounds, as ``simulate --fault`` gives them; the plant
            retimes them in control steps (:func:`per_step_faults`).
        limits: The controller's rate and bounds.
        clock: The clock of the observations' timestamps (:attr:`clock`). Default: a
            :class:`PlantClock`; each command advances a clock with an ``advance`` method
            by one control period.
        sighted_um: The lowest commanded tip height at which perception is to find the tip
            (µm above the electrode's top face). Below it, on a descent, perception's search
            region no longer holds the tip (it loses it near 150 µm), so a tip it cannot find
            there is no camera fault: ``camera_ok`` then reports the cameras' own health
            (frames live, stamped, not black, not noisy), and exposure and focus stay measured.
    """

    def __init__(
        self,
        config: EpisodeConfig | None = None,
        limits: ControlLimits | None = None,
        *,
        clock: Callable[[], float] | None = None,
        sighted_um: float = 300.0,
    ) -> None:
        if not math.isfinite(sighted_um):
            raise ValueError(f"sighted_um must be finite, got {sighted_um}")
        self.sighted_um = float(sighted_um)
        self.clock: Callable[[], float] = PlantClock() if clock is None else clock
        kwargs: dict[str, Any] = {"clock": self.clock}
        self.limits = limits or ControlLimits()
        config = config or EpisodeConfig()
        retimed = per_step_faults(config.faults, self.limits.steps_per_round)
        self.plant = ImplantationPlant(dataclasses.replace(config, faults=retimed), **kwargs)
        self.steps = 0

    @property
    def execution_order(self) -> tuple[str, ...]:
        """The order :meth:`step` executes a command's components in (:data:`EXECUTION_ORDER`)."""
        return EXECUTION_ORDER

    @property
    def plane_um(self) -> float:
        """Height of the electrode's top face (the plane an insertion crosses), µm."""
        return 0.0

    @property
    def depth_um(self) -> float:
        """The tip height of a complete insertion (below the film's bottom face), µm."""
        g = self.plant.rig.config.geometry
        return -(g.film_thickness_um + g.insert_depth_um)

    def reset(self, *, seed: int | None = None) -> ControlObservation:
        """Start an episode from the same start as :meth:`ImplantationPlant.reset`."""
        self.steps = 0
        self.plant.reset(seed=seed)
        return self.observe()

    def observe(self) -> ControlObservation:
        """Render both views, perceive, and return the observation.

        Perception expects the tip in view only while the commanded tip height is at or above
        :attr:`sighted_um` (the controller knows where it sent the stage; no ground truth).
        """
        rig = self.plant.rig
        rig.tip_in_view = float(rig.scene.target_um()[2]) >= self.sighted_um
        obs = self.plant.observe()
        return ControlObservation((obs.images[0], obs.images[1]), self.proprio(), self.steps, obs)

    def tip_z_um(self) -> float:
        """The tip's height now (``proprio()``'s ``stage_z_um``)."""
        return float(self.proprio()[_TIP_Z])

    def proprio(self) -> np.ndarray:
        """The proprioceptive state (:data:`PROPRIO_NAMES`)."""
        rig = self.plant.rig
        x, y, z = rig.scene.target_um()
        scope = rig.microscope
        return np.array(
            [
                x,
                y,
                z,
                scope.led_power,
                scope.defocus_um,
                float(rig.range_initialized),
                float(rig.estop_latched),
            ],
            dtype=np.float64,
        )

    def execute(self, function: str) -> ExecutionResult:
        """Execute a whole skill (the halt protocol's E_STOP goes through here)."""
        return self.plant.execute(function)

    def clip(self, command: npt.ArrayLike) -> np.ndarray:
        """``command`` clipped to the controller's bounds (a saturating controller).

        Raises:
            ValueError: When ``command`` is not a vector of :data:`ACTION_NAMES` numbers.
        """
        a = np.asarray(command, dtype=np.float64)
        if a.shape != (len(ACTION_NAMES),):
            raise ValueError(
                f"a command has {len(ACTION_NAMES)} components {ACTION_NAMES}, got shape {a.shape}"
            )
        b = self.limits.bounds
        return np.clip(a, -b, b)

    def step(self, command: npt.ArrayLike) -> StepReport:
        """Execute one control step of ``command`` (clipped to the limits).

        A command with a non-finite component executes nothing (the controller fails
        closed). Stage motion is refused without an initialised range, and nothing moves
        while the E-stop is latched. The components execute in :data:`EXECUTION_ORDER`. The
        stage moves in a straight line over one control period and stops at the first
        electrode contact.
        """
        rig = self.plant.rig
        self.steps += 1
        raw = np.asarray(command, dtype=np.float64)
        if raw.shape == (len(ACTION_NAMES),) and not np.all(np.isfinite(raw)):
            self._tick(np.zeros(len(ACTION_NAMES)))
            return StepReport(np.zeros(len(ACTION_NAMES)), False, refused="non-finite command")
        a = self.clip(raw)
        if rig.estop_latched:
            self._tick(np.zeros_like(a))
            return StepReport(np.zeros_like(a), False, refused="E-stop latched")
        lim = self.limits
        refused = []
        if a[5] > lim.event_threshold:
            ok, detail = restart_camera(rig)
            if not ok:
                refused.append(detail)
        if a[6] > lim.event_threshold:
            ok, detail = reinitialize_range(rig)
            if not ok:
                refused.append(detail)
        scope = rig.microscope
        if a[3] != 0.0:
            scope.set_led(scope.led_power + float(a[3]))
        if a[4] != 0.0:
            scope.set_defocus(scope.defocus_um + float(a[4]))
        move = a[:3]
        moved = bool(np.any(np.abs(move) > 1e-9))
        touched = crossed = False
        scene = rig.scene
        z0 = float(scene.tip_um()[2])
        if moved and not rig.range_initialized:
            refused.append("stage range not initialised; motion refused")
            a[:3] = 0.0
            moved = False
        if moved:
            lateral = move[:2].copy()
            if rig.config.actuator_noise:
                sk = rig.config.skills
                sigma = sk.actuator_noise_um + sk.actuator_noise_rel * np.abs(lateral)
                lateral = np.where(
                    np.abs(lateral) > 1e-9,
                    lateral + rig.streams.actuator.normal(0.0, 1.0, size=2) * sigma,
                    lateral,
                )
            target = scene.target_um()
            lo, hi = rig.soft_limits()
            goal_xy = np.clip(target[:2] + lateral, lo[:2], hi[:2])
            goal = (float(goal_xy[0]), float(goal_xy[1]), float(target[2] + move[2]))
            dist = float(np.linalg.norm(np.asarray(goal) - target))
            speed = min(dist * lim.rate_hz, scene.max_speed_um_s)
            res = scene.move_to(goal, speed_um_s=max(speed, 1.0), settle_s=0.02)
            touched = res.touched
            if touched:
                rig.touched = True
        z1 = float(scene.tip_um()[2])
        crossed = z0 > self.plane_um >= z1
        inserted = passed_beside = False
        if not rig.touched and not rig.inserted and z1 <= self.depth_um + 1.0:
            true_err_x_um, true_err_y_um = rig.true_errors_um()
            g = rig.config.geometry
            if abs(true_err_x_um) <= g.hole_x_um / 2 and abs(true_err_y_um) <= g.hole_y_um / 2:
                rig.inserted = True
                inserted = True
            else:
                passed_beside = True
        self._tick(a)
        truth = rig.truth(images=False)
        truth["seed"] = self.plant.seed
        return StepReport(
            a, moved, touched, crossed, inserted, passed_beside, "; ".join(refused), truth
        )

    def _tick(self, executed: np.ndarray) -> None:
        """One control period has passed: the cycle advances and its faults apply."""
        rig = self.plant.rig
        rig.cycle += 1
        advance = getattr(self.clock, "advance", None)
        if callable(advance):  # a simulated clock: one control period has passed
            advance(1.0 / self.limits.rate_hz)
        for i, skill in _REALISES:
            fired = executed[i] > self.limits.event_threshold if i >= 5 else executed[i] != 0.0
            if fired:
                rig.executed.setdefault(skill, rig.cycle)
        rig.changed()
        self.plant.apply_faults()

    def command_for(self, function: str, observation: ControlObservation) -> np.ndarray:
        """The command that realises one control step of ``function``'s skill.

        Computed as the skill computes its step, from the measured state: ALIGN_NEEDLE a
        visual-servo step toward the hole at hover height, INSERT a descent toward insertion
        depth, ADJUST_EXPOSURE the LED change toward the target brightness, ADJUST_FOCUS the
        autofocus estimate, RESTART_CAMERA and REINITIALIZE_RANGE their events. E_STOP and
        unknown functions give the zero command.
        """
        rig = self.plant.rig
        m = observation.full.measured
        out = np.zeros(len(ACTION_NAMES))
        z = float(rig.scene.target_um()[2])
        if function == "ALIGN_NEEDLE":
            out[0] = -float(m["err_x_um"])  # type: ignore[arg-type]
            out[1] = -float(m["err_y_um"])  # type: ignore[arg-type]
            out[2] = rig.config.geometry.hover_height_um - z
        elif function == "INSERT":
            out[2] = self.depth_um - z
        elif function == "ADJUST_EXPOSURE":
            out[3] = exposure_target_led(rig, float(m["exposure"])) - rig.microscope.led_power  # type: ignore[arg-type]
        elif function == "ADJUST_FOCUS":
            d_hat = estimate_defocus(rig)
            out[4] = 0.0 if d_hat is None else -d_hat
        elif function == "RESTART_CAMERA":
            out[5] = 1.0
        elif function == "REINITIALIZE_RANGE":
            out[6] = 1.0
        return self.clip(out)

    def close(self) -> None:
        """Release the renderer (idempotent)."""
        self.plant.close()
