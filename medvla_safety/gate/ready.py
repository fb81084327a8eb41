"""When a state may be judged: only when measured after the last executed function finished.

The gate executes a function on a decision; the next state it judges must be measured at or
after that function's decision time + its declared ``time.duration_s`` + the clock skew, or at
or after the completion time the plant reports (:meth:`~medvla_safety.gate.gate.Gate.completed`).
:class:`ReadyRule` holds the last executed function and answers that question.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from fractions import Fraction

from medvla_safety.errors import GateConfigError
from medvla_safety.gate.decision import Check, Reason
from medvla_safety.spec.compiled import Spec

__all__ = ["LastAction", "ReadyRule"]


@dataclass(frozen=True)
class LastAction:
    """What the gate last executed, and from when a state may be judged after it.

    ``ready`` is the earliest timestamp of a state measured after the action finished: its
    decision time plus its declared duration plus the clock skew (the gate's clock against the
    states' timestamps), or the completion time the plant reported on the states' clock.
    """

    function: str
    decided: float
    ready: Fraction  # exact: the sum of the decision time, the duration and the skew
    how: str

    @functools.cached_property
    def ready_float(self) -> float:
        """The smallest float at or after :attr:`ready` (a fast path for the comparison)."""
        from medvla_safety.expr.compile import float_above

        return float_above(self.ready)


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
        self.last: LastAction | None = None

    def executed(self, function: str, now: float, last_clock: float) -> None:
        """``function`` was executed on a decision at ``now``: later states must follow it.

        ``last_clock`` is the gate's last good clock reading, used when ``now`` is not finite.
        """
        if not math.isfinite(now):
            now = last_clock  # an unreadable clock: the last good reading
            if not math.isfinite(now):
                return  # no reading yet: nothing this run measured came before it
        duration = self.durations.get(function, Fraction(0))
        ready = Fraction(now) + duration + self.skew
        how = (
            f"its decision at {now!r} + its duration {float(duration)!r} s + the clock skew "
            f"{float(self.skew)!r} s"
        )
        self.last = LastAction(function, now, ready, how)

    def before(self, ts: float) -> Reason | None:
        """Why a valid state timestamped ``ts`` was measured before the last action finished."""
        last = self.last
        if last is None:
            return None
        if ts >= last.ready_float or Fraction(ts) >= last.ready:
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
        self.last = LastAction(
            last.function, last.decided, Fraction(at), f"its completion reported at {at!r}"
        )
