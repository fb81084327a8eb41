"""The halt protocol: E-stop, self-check, alarm and handover, as hooks the controller supplies.

A rejection runs the four steps in order through :func:`run_halt`; an exception in one step is
recorded in its :class:`~medvla_safety.runtime.gate.decision.HaltStep` and the next still runs.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from typing import Protocol, runtime_checkable

from medvla_safety.runtime.gate.decision import HaltStep, Reason

__all__ = ["HALT_STEPS", "HaltHooks", "LoggingHaltHooks", "quiet_gate_log", "run_halt"]

log = logging.getLogger("medvla_safety.gate")

HALT_STEPS = ("e_stop", "self_check", "alarm", "handover")
"""The halt protocol's steps, in the order they run."""


@runtime_checkable
class HaltHooks(Protocol):
    """The halt protocol's steps, supplied by the embedding controller.

    Each is called once per rejection, in this order; an exception in one is recorded and the
    next still runs.
    """

    def e_stop(self, reasons: tuple[Reason, ...]) -> None:
        """Stop the robot now."""
        ...

    def self_check(self) -> bool:
        """Run the hardware self-check; True when it passes."""
        ...

    def alarm(self, reasons: tuple[Reason, ...]) -> None:
        """Raise the audible/visible alarm."""
        ...

    def handover(self, reasons: tuple[Reason, ...]) -> None:
        """Hand control to the human operator."""
        ...


@contextlib.contextmanager
def quiet_gate_log() -> Iterator[None]:
    """Silence the gate's log inside campaigns that build many throwaway gates.

    Fuzzing and replays build unverified gates by the hundred, each warning loudly; inside
    this block the ``medvla_safety.runtime.gate`` logger is off, and afterwards it is as it was.
    """
    logger = logging.getLogger("medvla_safety.gate")
    before = logger.disabled
    logger.disabled = True
    try:
        yield
    finally:
        logger.disabled = before


class LoggingHaltHooks:
    """Default hooks: log each step at CRITICAL level (a real controller must supply its own)."""

    def e_stop(self, reasons: tuple[Reason, ...]) -> None:
        """Log the E-stop."""
        log.critical("E_STOP: %s", "; ".join(map(str, reasons)))

    def self_check(self) -> bool:
        """Log the self-check; report it as not run."""
        log.critical("self-check requested (no hardware hook supplied)")
        return False

    def alarm(self, reasons: tuple[Reason, ...]) -> None:
        """Log the alarm."""
        log.critical("ALARM: %s", "; ".join(map(str, reasons)))

    def handover(self, reasons: tuple[Reason, ...]) -> None:
        """Log the handover."""
        log.critical("handover to the operator requested")


def run_halt(
    hooks: HaltHooks,
    reasons: tuple[Reason, ...],
    interrupted: list[BaseException] | None = None,
) -> tuple[HaltStep, ...]:
    """Run every step of the halt protocol; how each went.

    A step that raises is recorded as failed and the next still runs, whatever it raised:
    a ``KeyboardInterrupt`` or ``SystemExit`` from a hook is recorded too, and appended to
    ``interrupted`` for the caller to re-raise once the decision is recorded (without
    ``interrupted``, the first one is re-raised after the last step).
    """
    steps: list[HaltStep] = []
    caught: list[BaseException] = [] if interrupted is None else interrupted
    for name in HALT_STEPS:
        try:
            hook = getattr(hooks, name)
            result = hook() if name == "self_check" else hook(reasons)
            ok = result is True if name == "self_check" else True
            steps.append(HaltStep(name, ok, "" if ok else "self-check did not pass"))
        except BaseException as exc:
            detail = _describe(exc)
            log.critical("halt step %s failed: %s", name, detail)
            steps.append(HaltStep(name, False, detail))
            if not isinstance(exc, Exception):
                caught.append(exc)
    if interrupted is None and caught:
        raise caught[0]
    return tuple(steps)


def _describe(exc: BaseException) -> str:
    try:
        return f"{type(exc).__name__}: {exc}"[:2000]
    except Exception:
        return f"{type(exc).__name__}: <unprintable>"
