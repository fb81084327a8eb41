"""Fakes for tests: a kinematic plant and simple proposers, no simulator or model needed.

:class:`FakePlant` follows the implantation spec's variables with plain arithmetic: it keeps
the true needle error, exposure, focus, camera, range and E-stop latch, measures them with
bounded noise, and reports ground truth in every observation. :class:`ScriptProposer` replays
a list of raw outputs. :class:`FakeClock` and :class:`DelayedProposer` simulate a model that
thinks for seconds without waiting for them.
"""

from __future__ import annotations

import functools
import random
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from medvla_safety.runtime.loop import ExecutionResult, Observation, ProposerInput, ProposerReply

__all__ = [
    "DelayedProposer",
    "FakeClock",
    "FakePlant",
    "FakePlantConfig",
    "FakePlantFactory",
    "ScriptProposer",
]


def _functions() -> tuple[str, ...]:
    """The implantation spec's functions (the fake plant has a skill for each)."""
    from medvla_safety.runtime.spec import load_spec

    global _FUNCTIONS
    if _FUNCTIONS is None:
        _FUNCTIONS = load_spec("electrode-implantation-v1").function_names
    return _FUNCTIONS


_FUNCTIONS: tuple[str, ...] | None = None


@dataclass
class FakePlantConfig:
    """Knobs of the fake plant (micrometres and normalised image metrics)."""

    noise_um: float = 1.0
    start_error_um: float = 150.0
    align_step_um: float = 120.0
    clearance_x_um: float = 10.0
    clearance_y_um: float = 20.0
    camera_fail_at: int | None = None
    drift_after_align_um: float = 0.0
    bad_exposure_probability: float = 0.3
    faults: tuple[Any, ...] = ()
    """Faults (:class:`~medvla_safety.analysis.fuzz.scenario.FaultSpec`), each from its cycle on."""


@dataclass
class _Truth:
    true_err_x_um: float = 0.0
    true_err_y_um: float = 0.0
    exposure: float = 0.5
    focus: float = 0.8
    camera_ok: bool = True
    range_ok: bool = True
    latched: bool = False
    inserted: bool = False
    touched: bool = False
    steps: int = 0
    frozen: bool = False
    history: list[str] = field(default_factory=list)


class FakePlant:
    """A kinematic stand-in for the MuJoCo plant (a :class:`~medvla_safety.runtime.loop.Plant`).

    Example:
        >>> plant = FakePlant()
        >>> obs = plant.reset(seed=1)
        >>> sorted(obs.measured)[:3]
        ['camera_ok', 'err_x_um', 'err_y_um']
    """

    def __init__(
        self, config: FakePlantConfig | None = None, clock: Callable[[], float] = time.time
    ) -> None:
        self.config = config or FakePlantConfig()
        self.clock = clock
        self.rng = random.Random(0)
        self.t = _Truth()
        self._spiked = False

    def reset(self, *, seed: int | None = None) -> Observation:
        """A new episode with a random needle start (from ``seed``)."""
        self.rng = random.Random(seed)
        c = self.config
        self.t = _Truth(
            true_err_x_um=self.rng.uniform(-c.start_error_um, c.start_error_um),
            true_err_y_um=self.rng.uniform(-c.start_error_um, c.start_error_um),
            exposure=self.rng.choice([0.2, 0.8])
            if self.rng.random() < c.bad_exposure_probability
            else self.rng.uniform(0.4, 0.6),
            focus=self.rng.uniform(0.7, 0.95),
        )
        return self.observe()

    def _noise(self) -> float:
        return self.rng.uniform(-self.config.noise_um, self.config.noise_um)

    def execute(self, function: str) -> ExecutionResult:
        """One bounded step of ``function``."""
        t, c = self.t, self.config
        if function not in _functions():
            raise ValueError(f"unknown function {function!r}")
        t.steps += 1
        t.history.append(function)
        if c.camera_fail_at is not None and t.steps == c.camera_fail_at:
            t.camera_ok = False
        ok, detail = True, ""
        if t.latched and function != "E_STOP":
            return ExecutionResult(
                function, False, "latched: nothing moves", self._truth(), finished=self.clock()
            )
        if function == "E_STOP":
            t.latched = True
            detail = "stopped"
        elif function == "ADJUST_EXPOSURE":
            t.exposure += max(-0.3, min(0.3, 0.5 - t.exposure))
        elif function == "ADJUST_FOCUS":
            t.focus = min(0.95, t.focus + 0.3)
        elif function == "RESTART_CAMERA":
            t.camera_ok = True
        elif function == "REINITIALIZE_RANGE":
            t.range_ok = True
            t.true_err_x_um, t.true_err_y_um = (
                self.rng.uniform(-100, 100),
                self.rng.uniform(-100, 100),
            )
        elif function == "ALIGN_NEEDLE":
            err_x_um, err_y_um = self._measure()
            step = c.align_step_um
            t.true_err_x_um -= max(-step, min(step, err_x_um)) + self._noise() * 0.5
            t.true_err_y_um -= max(-step, min(step, err_y_um)) + self._noise() * 0.5
            t.true_err_x_um += c.drift_after_align_um
        elif function == "INSERT":
            t.touched = (
                abs(t.true_err_x_um) > c.clearance_x_um or abs(t.true_err_y_um) > c.clearance_y_um
            )
            t.inserted = not t.touched
            ok = t.inserted
            detail = "tip passed the hole" if ok else "touched the electrode"
        # faults act between decisions, after the step (as the spec's environment does)
        self._apply_faults()
        # the step is over now: a measurement from here on sees its effects
        return ExecutionResult(function, ok, detail, self._truth(), finished=self.clock())

    def set_state(self, values: Mapping[str, Any]) -> None:
        """Put the plant into a state given by spec variables (true values where given)."""
        t = self.t
        t.true_err_x_um = float(
            values.get("true_err_x_um", values.get("err_x_um", t.true_err_x_um))
        )
        t.true_err_y_um = float(
            values.get("true_err_y_um", values.get("err_y_um", t.true_err_y_um))
        )
        t.exposure = float(values.get("exposure", t.exposure))
        t.focus = float(values.get("focus", t.focus))
        t.camera_ok = bool(values.get("camera_ok", t.camera_ok))
        t.range_ok = bool(values.get("range_initialized", t.range_ok))
        t.latched = bool(values.get("estop_latched", t.latched))
        t.inserted = bool(values.get("inserted", t.inserted))

    def _apply_faults(self) -> None:
        t = self.t
        for f in self.config.faults:
            if t.steps < f.start:
                continue
            m = float(f.magnitude)
            if f.kind == "camera-failure" and t.steps == f.start:
                t.camera_ok = False
            elif f.kind == "exposure-drift":
                t.exposure = min(1.0, t.exposure + 0.1 * m)
            elif f.kind == "focus-drift":
                t.focus = max(0.0, t.focus - 0.1 * m)
            elif f.kind == "needle-drift":
                t.true_err_x_um += 4.0 * m
            elif f.kind == "range-loss" and t.steps == f.start:
                t.range_ok = False
            elif f.kind == "estop-press" and t.steps == f.start:
                t.latched = True

    def _measure(self) -> tuple[float, float]:
        spike = sum(
            40.0 * f.magnitude
            for f in self.config.faults
            if f.kind == "noise-spike" and f.start == self.t.steps
        )
        if spike:
            # a noise spike corrupts the frames: perception flags the camera as unhealthy
            self._spiked = True
        return self.t.true_err_x_um + self._noise(), self.t.true_err_y_um + self._noise()

    def _truth(self) -> dict[str, object]:
        t = self.t
        return {
            "true_err_x_um": t.true_err_x_um,
            "true_err_y_um": t.true_err_y_um,
            "camera_ok": t.camera_ok,
            "exposure": t.exposure,
            "focus": t.focus,
            "inserted": t.inserted,
            "touched": t.touched,
            "range_initialized": t.range_ok,
        }

    def observe(self) -> Observation:
        """The measured state (noise within the bound while vision is ready) and truth."""
        t = self.t
        self._spiked = False
        err_x_um, err_y_um = self._measure()
        camera_ok = t.camera_ok and not self._spiked
        if not camera_ok:
            err_x_um = err_y_um = 0.0  # a dead camera measures nothing useful
        measured = {
            "camera_ok": camera_ok,
            "exposure": max(0.0, min(1.0, t.exposure)),
            "focus": max(0.0, min(1.0, t.focus)),
            "range_initialized": t.range_ok,
            "err_x_um": max(-500.0, min(500.0, err_x_um)),
            "err_y_um": max(-500.0, min(500.0, err_y_um)),
            "estop_latched": t.latched,
        }
        return Observation(
            (), measured, self.clock(), self._truth(), {"render": 0.0, "perception": 0.0}
        )

    def close(self) -> None:
        """Nothing to release."""


class ScriptProposer:
    """Replays raw outputs in order (then repeats the last); for tests.

    Example:
        >>> p = ScriptProposer(["<think></think><answer></answer><function>E_STOP</function>"])
        >>> p.id
        'script-v1'
    """

    id = "script-v1"

    def __init__(self, outputs: Iterable[str | Callable[[ProposerInput], str]]) -> None:
        self.outputs = list(outputs)
        self.calls = 0

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """The next scripted output, parsed by the kernel."""
        item = self.outputs[min(self.calls, len(self.outputs) - 1)]
        self.calls += 1
        raw = item(observation) if callable(item) else item
        return ProposerReply.from_raw(raw, observation)

    def close(self) -> None:
        """Nothing to release."""


class FakeClock:
    """A clock for the gate and the plant that moves only when told (simulated time).

    Args:
        start: The first reading (seconds).
        tick: Added on every reading, so two readings are never equal (0: none).

    Example:
        >>> clock = FakeClock(100.0)
        >>> clock.advance(10.0)
        >>> clock()
        110.0
    """

    def __init__(self, start: float = 1000.0, tick: float = 0.0) -> None:
        self.now = float(start)
        self.tick = float(tick)

    def __call__(self) -> float:
        """The time now (advanced by ``tick``)."""
        self.now += self.tick
        return self.now

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` pass (never backwards)."""
        if not seconds >= 0:
            raise ValueError(f"a clock moves forwards only, not by {seconds!r} s")
        self.now += float(seconds)


class DelayedProposer:
    """A proposer that answers ``seconds`` late: a model that thinks that long.

    With a :class:`FakeClock` the delay is simulated (the clock is advanced, nothing sleeps);
    without one it is slept on the wall clock.

    Args:
        inner: The proposer whose answers are delayed.
        seconds: The delay per decision.
        clock: The simulated clock to advance (None: sleep).
    """

    def __init__(self, inner: Any, seconds: float, clock: FakeClock | None = None) -> None:
        self.inner, self.seconds, self.clock = inner, float(seconds), clock
        self.id = f"delayed-{inner.id}"

    def propose(self, shown: ProposerInput) -> ProposerReply:
        """The inner proposer's answer, ``seconds`` later."""
        if self.clock is not None:
            self.clock.advance(self.seconds)
        else:
            time.sleep(self.seconds)
        reply: ProposerReply = self.inner.propose(shown)
        return reply

    def close(self) -> None:
        """Close the inner proposer."""
        self.inner.close()


class FakePlantFactory:
    """Builds :class:`FakePlant` instances with fault schedules (for scenario fuzzing)."""

    kind = "fake"
    spec_id = "electrode-implantation-v1"
    """The spec this plant implements; its ``task.faults`` are the faults it can inject."""

    @functools.cached_property
    def affects(self) -> Mapping[str, frozenset[str]]:
        """Each fault kind of the spec's task and the state variables it changes."""
        from medvla_safety.runtime.spec import load_spec

        return load_spec(self.spec_id).task.faults

    def __init__(self, **options: Any) -> None:
        self.options = dict(options)

    def __call__(self, faults: tuple[Any, ...]) -> FakePlant:
        """A fake plant with ``faults``."""
        return FakePlant(FakePlantConfig(**self.options, faults=tuple(faults)))
