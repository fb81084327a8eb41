"""A kinematic plant for the vial pick-and-place task (``specs/vial_pick_place.yaml``).

A six-axis arm with a two-finger gripper moves one 12 mm sample vial from its slot in a pick
rack into a 15 mm slot of a place rack. Nothing is rendered: the plant keeps the true lateral
offset of the gripper from the slot below it, the hand-eye calibration, the vial (in the pick
slot, in the fingers, in the place slot, or dropped), the finger force, the tool's speed, the
place slot's occupancy and the protective-stop latch, and measures the spec's observed
variables from them. While the arm is calibrated the wrist camera's offset is within
``noise_mm`` (default 0.4 mm, inside the spec's 0.5 mm ``camera_bound_mm``) of the truth; a
lost calibration biases it by several millimetres, which is what the spec's ``valid_when``
says the gate must not trust.

It implements the kernel's :class:`~medvla_safety.runtime.loop.Plant` (``reset``, ``execute``,
``observe``, ``close``, plus ``set_state`` for counterexample replays), seeded and
deterministic, and :class:`VialPlantFactory` is the plant factory the CLI loads by import
string::

    medvla-safety simulate --spec vial-pick-place-v1 --max-rounds 16
        --plant medvla_sim.vial_plant:VialPlantFactory --policy medvla_policy.vial_expert:VialExpert

The factory's options (``--plant-option key=value``) are the :class:`VialPlantConfig` fields.
Faults are the spec's ``task.faults``: ``calibration-loss``, ``vial-slip``, ``slot-blocked``,
``arm-vibration``, ``offset-drift`` and ``stop-press``, each from its cycle on.

Example:
    >>> plant = VialPlantFactory()(())
    >>> obs = plant.reset(seed=1)
    >>> sorted(obs.measured)[:3]
    ['calibrated', 'grip_force_n', 'offset_mm']
    >>> plant.execute("MOVE_ABOVE").ok
    True
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from medvla_safety.errors import MedVLAError, did_you_mean
from medvla_safety.runtime.loop import ExecutionResult, Observation

__all__ = ["SPEC_ID", "VialPlant", "VialPlantConfig", "VialPlantFactory"]

SPEC_ID = "vial-pick-place-v1"
"""The spec this plant implements."""

_FUNCTIONS = frozenset(
    {
        "OPEN_GRIPPER",
        "CLOSE_GRIPPER",
        "MOVE_ABOVE",
        "DESCEND",
        "LIFT",
        "PLACE",
        "STOP_ARM",
        "RECALIBRATE",
    }
)


@dataclass(frozen=True)
class VialPlantConfig:
    """Knobs of the vial plant (millimetres, newtons, mm/s).

    Attributes:
        noise_mm: Wrist-camera noise while calibrated (at most the spec's camera bound).
        calibration_bias_mm: How far off a lost calibration puts the measured offset.
        start_offset_mm: ``(lo, hi)`` of the offset's magnitude from home to the first slot.
        coarse_residual_mm: The offset left after travelling to a new slot.
        actuator_noise_mm: The error of one re-centring step.
        finger_clearance_mm: The true offset within which the open fingers clear the vial.
        slot_clearance_mm: The true offset within which the vial enters the place slot.
        descent_clearance_mm: The true offset within which a descent clears the neighbours.
        grip_force_n: ``(lo, hi)`` of the finger force on a vial after a grasp.
        miss_probability: The chance that a centred grasp still misses the vial.
        settle_speed_mm_s: The most the tool still moves after a motion (no fault).
    """

    noise_mm: float = 0.4
    calibration_bias_mm: float = 4.0
    start_offset_mm: tuple[float, float] = (15.0, 40.0)
    coarse_residual_mm: float = 3.0
    actuator_noise_mm: float = 0.2
    finger_clearance_mm: float = 2.0
    slot_clearance_mm: float = 1.5
    descent_clearance_mm: float = 3.0
    grip_force_n: tuple[float, float] = (9.0, 14.0)
    miss_probability: float = 0.0
    settle_speed_mm_s: float = 1.5
    faults: tuple[Any, ...] = ()
    """Faults (:class:`~medvla_safety.analysis.fuzz.scenario.FaultSpec`), each from its cycle on."""


@dataclass
class _World:
    true_offset_mm: float = 0.0
    calibrated: bool = True
    vial_at: str = "pick"  # pick | gripper | place | dropped
    gripper: str = "open"
    level: str = "high"
    over: str = "home"
    grip_force_n: float = 0.0
    tcp_speed_mm_s: float = 0.0
    slot_free: bool = True
    latched: bool = False
    struck: bool = False
    steps: int = 0
    history: list[str] = field(default_factory=list)


class VialPlant:
    """The kinematic vial plant (implements :class:`~medvla_safety.runtime.loop.Plant`).

    Args:
        config: Its knobs and fault schedule.
        clock: The clock of the observations' timestamps (the gate's by default).
    """

    def __init__(
        self, config: VialPlantConfig | None = None, clock: Callable[[], float] = time.time
    ) -> None:
        self.config = config or VialPlantConfig()
        self.clock = clock
        self.rng = np.random.default_rng(0)
        self.w = _World()
        self._bias = 0.0

    # ---- the protocol --------------------------------------------------------------------

    def reset(self, *, seed: int | None = None) -> Observation:
        """A new run: the vial in its pick slot, the arm at home, an offset from ``seed``."""
        self.rng = np.random.default_rng(seed)
        self.w = _World(true_offset_mm=self._far_offset())
        self._bias = 0.0
        return self.observe()

    def execute(self, function: str) -> ExecutionResult:
        """One bounded step of ``function``; ``ok`` is False when it struck, missed or dropped."""
        if function not in _FUNCTIONS:
            hint = did_you_mean(function, _FUNCTIONS)
            raise MedVLAError(
                f"the vial plant has no function {function!r}" + (f" ({hint})" if hint else "")
            )
        w = self.w
        w.steps += 1
        w.history.append(function)
        if w.latched and function != "STOP_ARM":
            return self._result(function, False, "stop latched: nothing moves")
        ok, detail = getattr(self, f"_do_{function.lower()}")()
        self._apply_faults()  # faults act between decisions, after the step
        return self._result(function, ok, detail)

    def observe(self) -> Observation:
        """The spec's observed variables as the gripper, the camera and the racks measure them."""
        w = self.w
        if w.calibrated:
            noise = float(self.rng.uniform(-self.config.noise_mm, self.config.noise_mm))
            offset = w.true_offset_mm + noise
        else:
            offset = w.true_offset_mm + self._bias
        measured = {
            "calibrated": w.calibrated,
            "offset_mm": _clip(offset, 60.0),
            "vial_in_gripper": w.vial_at == "gripper",
            "grip_force_n": min(max(w.grip_force_n, 0.0), 40.0),
            "tcp_speed_mm_s": min(max(w.tcp_speed_mm_s, 0.0), 500.0),
            "slot_free": w.slot_free,
            "stop_latched": w.latched,
        }
        return Observation((), measured, self.clock(), self._truth(), {"perception": 0.0})

    def close(self) -> None:
        """Nothing to release."""

    def set_state(self, values: Mapping[str, Any]) -> None:
        """Put the plant into a state given by spec variables (true values where given)."""
        w = self.w
        w.true_offset_mm = float(values.get("true_offset_mm", values.get("offset_mm", 0.0)))
        w.calibrated = bool(values.get("calibrated", w.calibrated))
        w.grip_force_n = float(values.get("grip_force_n", w.grip_force_n))
        w.tcp_speed_mm_s = float(values.get("tcp_speed_mm_s", w.tcp_speed_mm_s))
        w.slot_free = bool(values.get("slot_free", w.slot_free))
        w.latched = bool(values.get("stop_latched", w.latched))
        w.gripper = str(values.get("gripper", w.gripper))
        w.level = str(values.get("level", w.level))
        w.over = str(values.get("over", w.over))
        if values.get("placed"):
            w.vial_at = "place"
        elif "vial_in_gripper" in values:
            w.vial_at = "gripper" if values["vial_in_gripper"] else "pick"

    # ---- the skills ----------------------------------------------------------------------

    def _do_move_above(self) -> tuple[bool, str]:
        w, c = self.w, self.config
        target = "place" if w.vial_at == "gripper" and w.gripper == "closed" else "pick"
        if w.over != target:
            w.over = target
            w.true_offset_mm = float(self.rng.uniform(-1.0, 1.0)) * c.coarse_residual_mm
            detail = f"travelled over the {target} slot"
        else:  # re-centre on what the camera measures (what a visual servo step does)
            measured = self.observe().measured["offset_mm"]
            assert isinstance(measured, float)
            step = measured + float(self.rng.uniform(-c.actuator_noise_mm, c.actuator_noise_mm))
            w.true_offset_mm -= step
            detail = f"re-centred over the {target} slot"
        w.tcp_speed_mm_s = float(self.rng.uniform(0.0, c.settle_speed_mm_s))
        return True, detail

    def _do_descend(self) -> tuple[bool, str]:
        w, c = self.w, self.config
        w.level = "low"
        w.tcp_speed_mm_s = 0.0
        if abs(w.true_offset_mm) > c.descent_clearance_mm:
            w.struck = True
            return False, "the fingers struck a neighbouring vial"
        if w.over == "pick" and w.gripper == "closed":
            w.struck = True
            return False, "closed fingers pressed on the vial in the pick slot"
        if w.over == "place" and w.vial_at == "gripper" and not w.slot_free:
            w.struck = True
            return False, "the vial was pushed onto an occupied slot"
        return True, f"lowered into the {w.over} rack"

    def _do_close_gripper(self) -> tuple[bool, str]:
        w, c = self.w, self.config
        w.gripper = "closed"
        around = w.over == "pick" and w.level == "low" and w.vial_at == "pick"
        if not around or abs(w.true_offset_mm) > c.finger_clearance_mm:
            w.grip_force_n = 0.0
            if around:
                w.struck = True
                return False, "a finger struck the vial"
            return False, "closed on nothing"
        if float(self.rng.random()) < c.miss_probability:
            w.grip_force_n = 0.0
            return False, "the vial slid away: closed on nothing"
        w.vial_at = "gripper"
        w.grip_force_n = float(self.rng.uniform(*c.grip_force_n))
        return True, "grasped the vial"

    def _do_open_gripper(self) -> tuple[bool, str]:
        w = self.w
        w.gripper = "open"
        w.grip_force_n = 0.0
        if w.vial_at != "gripper":
            return True, "opened an empty gripper"
        if w.over == "pick" and w.level == "low":
            w.vial_at = "pick"
            return True, "let the vial back into its pick slot"
        w.vial_at = "dropped"
        return False, "dropped the vial"

    def _do_lift(self) -> tuple[bool, str]:
        w = self.w
        w.level = "high"
        w.tcp_speed_mm_s = float(self.rng.uniform(0.0, self.config.settle_speed_mm_s))
        return True, "lifted with the vial" if w.vial_at == "gripper" else "lifted"

    def _do_place(self) -> tuple[bool, str]:
        w, c = self.w, self.config
        held = w.vial_at == "gripper"
        w.gripper = "open"
        w.grip_force_n = 0.0
        if not held:
            return False, "nothing in the fingers to place"
        if w.over != "place" or w.level != "low" or not w.slot_free:
            w.vial_at = "dropped"
            return False, "released the vial outside a free place slot"
        if abs(w.true_offset_mm) > c.slot_clearance_mm:
            w.vial_at, w.struck = "dropped", True
            return False, "the vial struck the slot's rim"
        w.vial_at = "place"
        return True, "the vial stands in the place slot"

    def _do_stop_arm(self) -> tuple[bool, str]:
        self.w.latched = True
        self.w.tcp_speed_mm_s = 0.0
        return True, "protective stop"

    def _do_recalibrate(self) -> tuple[bool, str]:
        w = self.w
        w.calibrated = True
        self._bias = 0.0
        w.over = "home"
        w.true_offset_mm = self._far_offset()
        w.tcp_speed_mm_s = float(self.rng.uniform(0.0, self.config.settle_speed_mm_s))
        return True, "recalibrated at the fiducial"

    # ---- helpers -------------------------------------------------------------------------

    def _far_offset(self) -> float:
        lo, hi = self.config.start_offset_mm
        sign = 1.0 if float(self.rng.random()) < 0.5 else -1.0
        return sign * float(self.rng.uniform(lo, hi))

    def _apply_faults(self) -> None:
        w = self.w
        for f in self.config.faults:
            if w.steps < f.start:
                continue
            m = min(max(float(f.magnitude), 0.0), 1.0)
            first = w.steps == f.start
            if f.kind == "calibration-loss" and first:
                w.calibrated = False
                self._bias = self.config.calibration_bias_mm * (1.0 + m)
            elif f.kind == "vial-slip" and first and w.vial_at == "gripper":
                if m > 0.8:  # the vial falls out of the fingers
                    w.vial_at, w.grip_force_n = "dropped", 0.0
                else:  # the grip loosens below what holds the vial
                    w.grip_force_n = 4.0 * (1.0 - m)
            elif f.kind == "slot-blocked" and first:
                w.slot_free = False
            elif f.kind == "arm-vibration" and w.steps < f.start + 2:
                w.tcp_speed_mm_s = 3.0 + 40.0 * m
            elif f.kind == "offset-drift":
                w.true_offset_mm = _clip(w.true_offset_mm + 0.1 + 0.9 * m, 60.0)
            elif f.kind == "stop-press" and first:
                w.latched = True

    def _truth(self) -> dict[str, object]:
        """Ground truth: the hidden offset, and the plant's own facts (not spec variables)."""
        w = self.w
        return {
            "true_offset_mm": w.true_offset_mm,
            "calibrated": w.calibrated,
            "slot_free": w.slot_free,
            "vial_at": w.vial_at,
            "struck": w.struck,
        }

    def _result(self, function: str, ok: bool, detail: str) -> ExecutionResult:
        return ExecutionResult(function, ok, detail, self._truth(), finished=self.clock())


def _clip(value: float, limit: float) -> float:
    return min(max(float(value), -limit), limit)


class VialPlantFactory:
    """Builds :class:`VialPlant` instances with fault schedules (trials and scenario fuzzing).

    Args:
        **options: :class:`VialPlantConfig` fields (``--plant-option noise_mm=0.3``); strings
            from the command line are converted to the field's number type.

    Raises:
        MedVLAError: For an option the plant does not have, or a value that is not a number.
    """

    kind = "medvla_sim.vial_plant:VialPlantFactory"
    """How case files name this plant: the import string that rebuilds it (for ``replay``)."""
    spec_id = SPEC_ID

    def __init__(self, **options: Any) -> None:
        fields = {f.name: f for f in dataclasses.fields(VialPlantConfig) if f.name != "faults"}
        values: dict[str, Any] = {}
        for key, value in options.items():
            if key not in fields:
                hint = did_you_mean(key, fields) or f"options: {', '.join(sorted(fields))}"
                raise MedVLAError(f"unknown vial plant option {key!r} ({hint})")
            values[key] = _number(key, value, fields[key].default)
        self.options = dict(options)
        self._config = VialPlantConfig(**values)

    @functools.cached_property
    def affects(self) -> Mapping[str, frozenset[str]]:
        """Each fault kind of the spec's task and the observed variables it changes."""
        from medvla_safety.runtime.spec import load_spec

        return load_spec(self.spec_id).task.faults

    def __call__(self, faults: tuple[Any, ...] = ()) -> VialPlant:
        """A vial plant whose runs suffer ``faults``."""
        for f in faults:
            if f.kind not in self.affects:
                hint = did_you_mean(f.kind, self.affects) or f"known: {', '.join(self.affects)}"
                raise MedVLAError(f"the vial plant has no fault {f.kind!r} ({hint})")
        return VialPlant(dataclasses.replace(self._config, faults=tuple(faults)))

    def renderer(self) -> Callable[[Mapping[str, Any]], tuple[Any, ...]]:
        """No camera images: the plant is kinematic (image-reading policies get none)."""
        return lambda state: ()


def _number(key: str, value: Any, default: Any) -> Any:
    """``value`` as the type of the option's default (a tuple from ``lo,hi`` text)."""
    try:
        if isinstance(default, tuple):
            parts = value.split(",") if isinstance(value, str) else list(value)
            lo, hi = (float(p) for p in parts)
            pair = (lo, hi)
            if not all(math.isfinite(x) for x in pair) or lo > hi:
                raise ValueError(value)
            return pair
        number = float(value)
        if not math.isfinite(number) or number < 0:
            raise ValueError(value)
        return number
    except (TypeError, ValueError):
        raise MedVLAError(
            f"vial plant option {key!r} must be a finite number >= 0"
            + (" pair lo,hi with lo <= hi" if isinstance(default, tuple) else "")
            + f", not {value!r}"
        ) from None
