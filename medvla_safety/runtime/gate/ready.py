"""When a state may be judged: only when measured after the last executed function finished.

The gate executes a function on a decision; the next state it judges must be measured at or
after that function's decision time + its declared ``time.duration_s`` + the clock skew, or at
or after the completion time the plant reports
(:meth:`~medvla_safety.runtime.gate.gate.Gate.completed`).
:class:`ReadyRule` holds the last executed function and answers that question.
"""

from __future__ import annotations

import math
from fractions import Fraction

from medvla_safety.errors import GateConfigError
from medvla_safety.runtime.expr.compile import float_above, float_below
from medvla_safety.runtime.gate.decision import Check, Reason, safe_text
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["LastAction", "ReadyRule", "clock_reading"]


class LastAction:
    """What the gate last executed, and from when a state may be judged after it.

    :attr:`ready` is the earliest timestamp of a state measured after the action finished:
    its decision time plus its declared duration plus the clock skew (the gate's clock against
    the states' timestamps), or the completion time the plant reported on the states' clock.
    ``lower <= ready <= upper`` are floats bracketing it, computed with two float additions:
    a timestamp at or above ``upper`` follows the action and one below ``lower`` does not, with
    no exact arithmetic; only a timestamp between them is compared with :attr:`ready` exactly.
    """

    __slots__ = ("_duration", "_skew", "decided", "function", "lower", "reported", "upper")

    def __init__(
        self,
        function: str,
        decided: float,
        lower: float,
        upper: float,
        duration: Fraction | None = None,
        skew: Fraction | None = None,
        reported: float | None = None,
    ) -> None:
        self.function = function
        self.decided = decided
        self.lower = lower
        self.upper = upper
        self._duration = duration
        self._skew = skew
        self.reported = reported  # the completion time the plant reported, if it did

    @property
    def ready(self) -> Fraction:
        """Exact: the decision time + the duration + the skew, or the reported completion."""
        if self.reported is not None:
            return Fraction(self.reported)
        assert self._duration is not None and self._skew is not None
        return Fraction(self.decided) + self._duration + self._skew

    @property
    def how(self) -> str:
        """How :attr:`ready` was found, for the rejection's message."""
        if self.reported is not None:
            return f"its completion reported at {self.reported!r}"
        assert self._duration is not None and self._skew is not None
        return (
            f"its decision at {self.decided!r} + its duration {float(self._duration)!r} s + "
            f"the clock skew {float(self._skew)!r} s"
        )


class ReadyRule:
    """The last function the gate executed in this run, and the rule it sets for the next state.

    Args:
        spec: The spec: its ``time.duration_s`` and ``time.max_clock_skew_s`` (0 without a
            time section).
    """

    def __init__(self, spec: Spec) -> None:
        timing = spec.timing
        self.durations: dict[str, Fraction] = {} if timing is None else dict(timing.duration_s)
        self.skew = Fraction(0) if timing is None else timing.max_clock_skew_s
        self._last: LastAction | None = None
        # the last execution, (function, decision time), until its LastAction is needed
        self._done: tuple[str, float] | None = None
        # per function: its duration, and the floats just below and above duration + skew
        self._extra: dict[str, tuple[Fraction, float, float]] = {}
        for name in spec.function_names:
            duration = self.durations.get(name, Fraction(0))
            extra = duration + self.skew
            self._extra[name] = (duration, float_below(extra), float_above(extra))

    @property
    def last(self) -> LastAction | None:
        """What the gate last executed in this run, and from when a state may follow it."""
        done = self._done
        if done is not None:  # built on first use: most executions are reported complete
            self._done = None
            function, now = done
            duration, below, above = self._extra[function]
            # a rounded sum lies within one float of the exact one: one step out brackets it
            self._last = LastAction(
                function,
                now,
                math.nextafter(now + below, -math.inf),
                math.nextafter(now + above, math.inf),
                duration,
                self.skew,
            )
        return self._last

    @last.setter
    def last(self, value: LastAction | None) -> None:
        self._done = None
        self._last = value

    def executed(self, function: str, now: float, last_clock: float) -> None:
        """``function`` was executed on a decision at ``now``: later states must follow it.

        ``last_clock`` is the gate's last good clock reading, used when ``now`` is not finite.
        """
        if not math.isfinite(now):
            now = last_clock  # an unreadable clock: the last good reading
            if not math.isfinite(now):
                return  # no reading yet: nothing this run measured came before it
        self._done = (function, now)

    def before(self, ts: float) -> Reason | None:
        """Why a valid state timestamped ``ts`` was measured before the last action finished."""
        done = self._done
        if done is not None:
            now = done[1]
            # Sterbenz: with 0 < now <= ts <= 2 now, ts - now is exact, so a difference at or
            # above the float above duration + skew is a state measured after it, exactly
            if (
                type(ts) is float
                and 0.0 < now <= ts <= now + now
                and ts - now >= self._extra[done[0]][2]
            ):
                return None
        last = self.last
        if last is None or ts >= last.upper:
            return None
        if ts >= last.lower and Fraction(ts) >= last.ready:
            return None
        return Reason(
            Check.STATE,
            "before-last-action",
            f"the state was measured at {ts!r}, before {last.function} (allowed at "
            f"{last.decided!r}) had finished: a state is judged only when measured at or "
            f"after {float(last.ready)!r} ({last.how}); measure again after the execution",
        )

    def check_completion(self, function: str, at: float) -> LastAction:
        """The last action, when ``function`` finishing at ``at`` may be reported for it.

        Raises:
            GateConfigError: Nothing was executed, ``function`` is not the last executed
                function, or ``at`` lies before its decision less the clock skew.
        """
        last = self.last
        if last is None:
            raise GateConfigError(
                f"completed({function!r}): the gate has executed nothing in this run"
            )
        if function != last.function:
            raise GateConfigError(
                f"completed({function!r}): the last function the gate executed is "
                f"{last.function!r} (report the completion of that one)"
            )
        if Fraction(at) < Fraction(last.decided) - self.skew:
            raise GateConfigError(
                f"completed({function!r}, at={at!r}): that is before its decision at "
                f"{last.decided!r} (less the clock skew {float(self.skew)!r} s)"
            )
        return last

    def completed(self, last: LastAction, at: float) -> None:
        """The plant's report (checked by :meth:`check_completion`) now sets the rule."""
        self.last = LastAction(last.function, last.decided, at, at, reported=at)


def clock_reading(t: object, last: float) -> tuple[float, Reason | None]:
    """A clock reading the gate's fast path did not accept: (time, why it is not usable).

    An int is taken as a float; anything else that is not a finite float is ``bad-clock``
    (time NaN), and a reading before ``last`` (the last good one) is ``clock-backwards``.
    """
    if type(t) is int:
        try:
            t = float(t)
        except OverflowError as exc:
            return math.nan, Reason(Check.STATE, "bad-clock", f"the clock failed: {safe_text(exc)}")
    if type(t) is not float or not math.isfinite(t):
        shown = safe_text(t) if type(t) is float else type(t).__name__
        return math.nan, Reason(
            Check.STATE, "bad-clock", f"the clock read {shown}, not a finite float"
        )
    if t < last:
        return t, Reason(
            Check.STATE, "clock-backwards", f"the clock went backwards ({t!r} after {last!r})"
        )
    return t, None
