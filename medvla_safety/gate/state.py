"""Check 2a of the gate: the state is validated before any guard runs.

Missing or extra fields, wrong types (a bool where a number goes counts as wrong), NaN,
infinity, values outside the spec's domains, and stale or future timestamps are rejections
with a reason. Domain bounds are compared exactly (see :mod:`medvla_safety.expr.compile`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Final

from medvla_safety.expr.compile import float_above, float_below
from medvla_safety.expr.nodes import Kind
from medvla_safety.spec.compiled import Spec

__all__ = ["TIMESTAMP", "StateProblem", "StateValidator"]

TIMESTAMP: Final = "timestamp"
"""The reserved state field: when the state was measured, in the gate's clock (seconds)."""


@dataclass(frozen=True, slots=True)
class StateProblem:
    """Why a state is invalid: a stable code, the field and a message."""

    code: str
    field: str | None
    message: str


class StateValidator:
    """Validates states for one spec; built once, used on every decision."""

    def __init__(self, spec: Spec, *, max_age_s: float, max_future_s: float) -> None:
        if not (math.isfinite(max_age_s) and max_age_s > 0):
            raise ValueError("max_age_s must be a positive number")
        if not (math.isfinite(max_future_s) and max_future_s >= 0):
            raise ValueError("max_future_s must be a non-negative number")
        self.max_age_s = max_age_s
        self.max_future_s = max_future_s
        self.names = frozenset(v.name for v in spec.gate_variables)
        self.hidden = frozenset(v.name for v in spec.variables.values() if v.role == "hidden")
        checks: list[tuple[str, str, Any, Any]] = []
        for v in spec.gate_variables:
            k = v.type.kind
            if k is Kind.BOOL:
                checks.append((v.name, "bool", None, None))
            elif k is Kind.ENUM:
                checks.append((v.name, "enum", frozenset(v.type.members), v.type.members))
            elif k is Kind.INT:
                checks.append((v.name, "int", int(v.lo or 0), int(v.hi or 0)))
            else:
                assert v.lo is not None and v.hi is not None
                # exact: a float x satisfies lo <= x <= hi iff it satisfies these float bounds
                checks.append(
                    (v.name, "real", float_above(Fraction(v.lo)), float_below(Fraction(v.hi)))
                )
        self.checks = tuple(checks)
        self.domains = {v.name: v.domain_text() for v in spec.gate_variables}

    def validate(self, state: object, now: float) -> StateProblem | None:
        """None when ``state`` is valid at time ``now``, else the first problem."""
        if not isinstance(state, Mapping):
            return StateProblem(
                "not-a-mapping", None, f"the state must be a mapping, not {type(state).__name__}"
            )
        keys = state.keys()
        if len(keys) != len(self.names) + 1 or (keys - {TIMESTAMP}) != self.names:
            missing = sorted(self.names - set(keys))
            if missing:
                return StateProblem(
                    "missing-field", missing[0], f"the state lacks {', '.join(missing)}"
                )
            extra = sorted(str(k) for k in set(keys) - self.names - {TIMESTAMP})
            if extra:
                name = extra[0]
                if name in self.hidden:
                    return StateProblem(
                        "hidden-field",
                        name,
                        f"{name!r} is ground truth the gate must never be given",
                    )
                return StateProblem("extra-field", name, f"unexpected field {name!r} in the state")
            return StateProblem(
                "missing-field", TIMESTAMP, f"the state lacks {TIMESTAMP!r} (when it was measured)"
            )
        for name, kind, a, b in self.checks:
            value = state[name]
            t = type(value)
            if kind == "real":
                if isinstance(value, float):
                    if not (a <= value <= b):
                        if value != value:
                            return StateProblem("not-finite", name, f"{name} is NaN")
                        if value in (math.inf, -math.inf):
                            return StateProblem("not-finite", name, f"{name} is {value}")
                        return StateProblem(
                            "out-of-domain",
                            name,
                            f"{name} = {value!r} is outside {self.domains[name]}",
                        )
                elif t is int:
                    if not (a <= value <= b):
                        return StateProblem(
                            "out-of-domain",
                            name,
                            f"{name} = {value!r} is outside {self.domains[name]}",
                        )
                else:
                    return StateProblem(
                        "wrong-type", name, f"{name} must be a number, not {t.__name__}"
                    )
            elif kind == "bool":
                if t is not bool:
                    return StateProblem(
                        "wrong-type", name, f"{name} must be a bool, not {t.__name__}"
                    )
            elif kind == "int":
                if t is not int:
                    return StateProblem(
                        "wrong-type", name, f"{name} must be an int, not {t.__name__}"
                    )
                if not (a <= value <= b):
                    return StateProblem(
                        "out-of-domain", name, f"{name} = {value!r} is outside {self.domains[name]}"
                    )
            else:
                if t is not str or value not in a:
                    return StateProblem(
                        "out-of-domain", name, f"{name} = {value!r} is not one of {', '.join(b)}"
                    )
        ts = state[TIMESTAMP]
        if type(ts) not in (float, int):
            return StateProblem(
                "wrong-type", TIMESTAMP, f"{TIMESTAMP} must be a number, not {type(ts).__name__}"
            )
        if not math.isfinite(ts):
            return StateProblem("not-finite", TIMESTAMP, f"{TIMESTAMP} is {ts}")
        age = now - ts
        if age > self.max_age_s:
            return StateProblem(
                "stale",
                TIMESTAMP,
                f"the state is {age:.3f} s old; at most {self.max_age_s} s allowed",
            )
        if age < -self.max_future_s:
            return StateProblem(
                "future", TIMESTAMP, f"the state is {-age:.3f} s in the future; clocks disagree"
            )
        return None
