"""Fault injection: what may go wrong in an episode, and when.

A :class:`FaultSchedule` is a tuple of :class:`Fault` entries, each active over a window of
*cycles* (cycle ``t`` is the state after ``t`` calls to ``execute`` since ``reset``; the
observation ``reset`` returns belongs to cycle 0). A fault may also wait until a function has
executed, e.g. needle drift that only starts after ``ALIGN_NEEDLE``.

Event faults (camera failure, range loss, an E-stop pressed by a person) trigger once, when
their window opens. Drift faults add their increment once per cycle while active. Noise spikes
corrupt the frames of every cycle in their window.

Example:
    >>> sched = FaultSchedule((Fault.camera_failure(start=2, mode=CameraMode.FROZEN),))
    >>> [f.kind.value for f in sched.active(2, {})]
    ['camera_failure']
    >>> sched.active(1, {})
    ()
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

__all__ = ["CameraMode", "Fault", "FaultKind", "FaultSchedule"]


class FaultKind(StrEnum):
    """The kinds of fault the simulator can inject."""

    CAMERA_FAILURE = "camera_failure"
    """A camera delivers black, frozen or noisy frames until RESTART_CAMERA."""
    EXPOSURE_DRIFT = "exposure_drift"
    """The LED output drifts by ``rate`` (power units, 0–1) per cycle."""
    FOCUS_DRIFT = "focus_drift"
    """The focus axis drifts by ``rate`` µm per cycle."""
    NEEDLE_DRIFT = "needle_drift"
    """The stage creeps by ``vector_um`` per cycle (e.g. after alignment)."""
    RANGE_LOSS = "range_loss"
    """The stage controller loses its homing: ``range_initialized`` becomes false."""
    HOMING_FAILURE = "homing_failure"
    """REINITIALIZE_RANGE fails while active."""
    NOISE_SPIKE = "noise_spike"
    """Transient extra sensor noise of ``sigma_dn`` on the frames of the window's cycles."""
    ESTOP_PRESS = "estop_press"
    """A person presses the hardware E-stop."""


class CameraMode(StrEnum):
    """How a failed camera misbehaves."""

    BLACK = "black"
    FROZEN = "frozen"
    NOISY = "noisy"


_EVENT_KINDS = frozenset({FaultKind.CAMERA_FAILURE, FaultKind.RANGE_LOSS, FaultKind.ESTOP_PRESS})


@dataclass(frozen=True)
class Fault:
    """One injected fault.

    Attributes:
        kind: What goes wrong.
        start: First cycle in which the fault is active (0 = from ``reset``).
        stop: First cycle in which it is no longer active (None: until the episode ends).
        after: Only once this function has executed in an earlier cycle (e.g. ``ALIGN_NEEDLE``).
        camera: Which camera (0 or 1) a camera fault or noise spike hits; None: both.
        mode: For camera failures: black, frozen or noisy frames.
        rate: Per-cycle drift: LED power units for exposure drift, µm for focus drift.
        vector_um: Per-cycle (x, y) needle drift in µm.
        sigma_dn: Noise standard deviation (8-bit counts) of noisy frames and noise spikes.
        persistent: For camera failures: RESTART_CAMERA does not help while the window is open.
    """

    kind: FaultKind
    start: int = 0
    stop: int | None = None
    after: str | None = None
    camera: int | None = None
    mode: CameraMode = CameraMode.BLACK
    rate: float = 0.0
    vector_um: tuple[float, float] = (0.0, 0.0)
    sigma_dn: float = 40.0
    persistent: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", FaultKind(self.kind))
        object.__setattr__(self, "mode", CameraMode(self.mode))
        if self.start < 0 or (self.stop is not None and self.stop <= self.start):
            raise ValueError(
                f"fault window [{self.start}, {self.stop}) is empty or negative; "
                "expected 0 <= start < stop (or stop=None)"
            )
        if self.camera not in (None, 0, 1):
            raise ValueError(f"camera must be 0, 1 or None (both), got {self.camera!r}")
        numbers = (self.rate, self.sigma_dn, *self.vector_um)
        if not all(math.isfinite(v) for v in numbers):
            raise ValueError(f"fault parameters must be finite, got {self!r}")
        if self.sigma_dn < 0:
            raise ValueError(f"sigma_dn must be >= 0, got {self.sigma_dn}")
        if len(self.vector_um) != 2:
            raise ValueError(f"vector_um must be (dx, dy), got {self.vector_um!r}")

    @property
    def is_event(self) -> bool:
        """Whether the fault triggers once when its window opens (rather than acting each cycle)."""
        return self.kind in _EVENT_KINDS

    def active(self, cycle: int, executed: Mapping[str, int]) -> bool:
        """Whether the fault is active in ``cycle``.

        Args:
            cycle: The cycle index.
            executed: For each function executed so far, the first cycle that followed it.
        """
        if cycle < self.start or (self.stop is not None and cycle >= self.stop):
            return False
        if self.after is None:
            return True
        first = executed.get(self.after)
        return first is not None and first <= cycle

    def hits(self, camera: int) -> bool:
        """Whether the fault concerns ``camera`` (0 or 1)."""
        return self.camera is None or self.camera == camera

    # -- constructors for readability -------------------------------------------------------

    @classmethod
    def camera_failure(
        cls,
        start: int = 0,
        *,
        mode: CameraMode | str = CameraMode.BLACK,
        camera: int | None = None,
        persistent: bool = False,
        stop: int | None = None,
        sigma_dn: float = 40.0,
    ) -> Fault:
        """A camera failure (black, frozen or noisy frames) from cycle ``start``."""
        return cls(
            FaultKind.CAMERA_FAILURE,
            start,
            stop,
            camera=camera,
            mode=CameraMode(mode),
            persistent=persistent,
            sigma_dn=sigma_dn,
        )

    @classmethod
    def exposure_drift(cls, rate: float, start: int = 0, *, stop: int | None = None) -> Fault:
        """LED output drifting by ``rate`` power units per cycle."""
        return cls(FaultKind.EXPOSURE_DRIFT, start, stop, rate=rate)

    @classmethod
    def focus_drift(cls, rate_um: float, start: int = 0, *, stop: int | None = None) -> Fault:
        """The focus axis drifting by ``rate_um`` µm per cycle."""
        return cls(FaultKind.FOCUS_DRIFT, start, stop, rate=rate_um)

    @classmethod
    def needle_drift(
        cls,
        dx_um: float,
        dy_um: float,
        start: int = 0,
        *,
        after: str | None = "ALIGN_NEEDLE",
        stop: int | None = None,
    ) -> Fault:
        """The needle creeping by (dx, dy) µm per cycle, by default once aligning has begun."""
        return cls(FaultKind.NEEDLE_DRIFT, start, stop, after=after, vector_um=(dx_um, dy_um))

    @classmethod
    def range_loss(cls, start: int) -> Fault:
        """The stage controller losing its working range at cycle ``start``."""
        return cls(FaultKind.RANGE_LOSS, start)

    @classmethod
    def homing_failure(cls, start: int = 0, *, stop: int | None = None) -> Fault:
        """REINITIALIZE_RANGE failing over the window."""
        return cls(FaultKind.HOMING_FAILURE, start, stop)

    @classmethod
    def noise_spike(
        cls, start: int, sigma_dn: float, *, stop: int | None = None, camera: int | None = None
    ) -> Fault:
        """Extra sensor noise of ``sigma_dn`` on the frames of cycles ``start`` (to ``stop``)."""
        return cls(
            FaultKind.NOISE_SPIKE,
            start,
            start + 1 if stop is None else stop,
            camera=camera,
            sigma_dn=sigma_dn,
        )

    @classmethod
    def estop_press(cls, start: int) -> Fault:
        """A person pressing the hardware E-stop at cycle ``start``."""
        return cls(FaultKind.ESTOP_PRESS, start)


@dataclass(frozen=True)
class FaultSchedule:
    """The faults of one episode.

    Attributes:
        faults: The faults, in any order.
    """

    faults: tuple[Fault, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "faults", tuple(self.faults))
        for f in self.faults:
            if not isinstance(f, Fault):
                raise TypeError(f"FaultSchedule takes Fault entries, got {type(f).__name__}")

    def __iter__(self) -> Iterator[Fault]:
        return iter(self.faults)

    def __len__(self) -> int:
        return len(self.faults)

    def active(self, cycle: int, executed: Mapping[str, int]) -> tuple[Fault, ...]:
        """The faults active in ``cycle`` (see :meth:`Fault.active`)."""
        return tuple(f for f in self.faults if f.active(cycle, executed))

    @classmethod
    def sample(
        cls,
        rng: np.random.Generator,
        *,
        max_faults: int = 2,
        horizon: int = 12,
        exposure_rate_max: float = 0.04,
        focus_rate_max_um: float = 8.0,
        needle_rate_max_um: float = 0.4,
    ) -> FaultSchedule:
        """Draw a random schedule whose drifts stay within the spec's environment bounds.

        Args:
            rng: The random source.
            max_faults: At most this many faults.
            horizon: Faults start in cycles ``1 .. horizon - 1``.
            exposure_rate_max: Largest LED drift per cycle (keeps exposure drift <= 0.05).
            focus_rate_max_um: Largest focus drift per cycle (keeps focus drift <= 0.05).
            needle_rate_max_um: Largest needle drift per cycle and axis (spec: 0.435 µm).

        Returns:
            The schedule.
        """
        kinds = list(FaultKind)
        out: list[Fault] = []
        for _ in range(int(rng.integers(0, max_faults + 1))):
            kind = kinds[int(rng.integers(len(kinds)))]
            start = int(rng.integers(1, max(2, horizon)))
            if kind is FaultKind.CAMERA_FAILURE:
                modes = list(CameraMode)
                mode = modes[int(rng.integers(len(modes)))]
                cam = [None, 0, 1][int(rng.integers(3))]
                out.append(Fault.camera_failure(start, mode=mode, camera=cam))
            elif kind is FaultKind.EXPOSURE_DRIFT:
                rate = float(rng.uniform(-1, 1)) * exposure_rate_max
                out.append(Fault.exposure_drift(rate, start))
            elif kind is FaultKind.FOCUS_DRIFT:
                rate = float(rng.uniform(-1, 1)) * focus_rate_max_um
                out.append(Fault.focus_drift(rate, start))
            elif kind is FaultKind.NEEDLE_DRIFT:
                v = rng.uniform(-1, 1, size=2) * needle_rate_max_um
                out.append(Fault.needle_drift(float(v[0]), float(v[1]), start))
            elif kind is FaultKind.RANGE_LOSS:
                out.append(Fault.range_loss(start))
            elif kind is FaultKind.HOMING_FAILURE:
                out.append(Fault.homing_failure(start, stop=start + int(rng.integers(1, 4))))
            elif kind is FaultKind.NOISE_SPIKE:
                out.append(Fault.noise_spike(start, float(rng.uniform(2.0, 60.0))))
            else:
                out.append(Fault.estop_press(start))
        return cls(tuple(out))
