"""Check 2a of the gate: the state is copied once, then validated before any guard runs.

:meth:`StateValidator.snapshot` reads the caller's mapping exactly once into a plain ``dict``
of exact built-in values (``bool``, ``int``, ``float``, ``str``; numpy scalars converted);
everything after (validation, guards, the audit record) reads only that copy, so a mapping
whose values change between reads cannot show the guard other values than were validated.
Missing or extra fields, keys that are not exactly ``str``, wrong types (a bool where a
number goes, or a subclass of ``float``/``int``/``str``/``bool``, counts as wrong), NaN,
infinity, values outside the spec's domains, and stale or future timestamps are rejections
with a reason. Domain bounds are compared exactly (see :mod:`medvla_safety.runtime.expr.compile`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Final, cast

from medvla_safety.runtime.expr.compile import define_function, float_above, float_below
from medvla_safety.runtime.expr.nodes import Kind
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["TIMESTAMP", "StateProblem", "StateValidator", "exact_value"]

TIMESTAMP: Final = "timestamp"
"""The reserved state field: when the state was measured, in the gate's clock (seconds)."""


_NUMPY_SCALARS: Final = frozenset(
    {
        "bool",
        "bool_",
        "str_",
        "float16",
        "float32",
        "float64",
        "int8",
        "int16",
        "int32",
        "int64",
        "uint8",
        "uint16",
        "uint32",
        "uint64",
        "intc",
        "intp",
        "uintc",
        "uintp",
        "longlong",
        "ulonglong",
        "double",
        "single",
        "half",
        "short",
        "ushort",
        "byte",
        "ubyte",
    }
)
_EXACT: Final = (bool, int, float, str)
_EXACT_TYPES: Final = frozenset(_EXACT)


def exact_value(value: object) -> object:
    """``value`` as an exact built-in value when it is one (or a numpy scalar), else itself.

    A numpy scalar becomes the Python value of its ``item()``; anything else is returned
    unchanged, for the type checks to reject (a ``float`` subclass stays what it is).

    Example:
        >>> exact_value(3)
        3
    """
    t = type(value)
    if t in _EXACT or value is None:
        return value
    if t.__module__ == "numpy" and t.__name__ in _NUMPY_SCALARS:
        item = value.item()  # type: ignore[attr-defined]
        if type(item) in _EXACT:
            return item
    return value


def _show(value: object, limit: int = 80) -> str:
    """A short repr for messages; never raises, never long."""
    try:
        text = repr(value) if type(value) in _EXACT_TYPES else f"<{type(value).__name__}>"
    except Exception:  # pragma: no cover - exact built-ins print
        text = "<unprintable>"
    return text if len(text) <= limit else text[: limit - 1] + "…"


@dataclass(frozen=True, slots=True)
class StateProblem:
    """Why a state is invalid: a stable code, the field and a message."""

    code: str
    field: str | None
    message: str


class StateValidator:
    """Validates states for one spec; built once, used on every decision."""

    def __init__(self, spec: Spec, *, max_age_s: float, max_future_s: float) -> None:
        from medvla_safety.errors import GateConfigError

        for label, value, least in (
            ("max_age_s", max_age_s, 0),
            ("max_future_s", max_future_s, -1),
        ):
            if type(value) not in (int, float) or not math.isfinite(value) or value <= least:
                raise GateConfigError(
                    f"{label} must be a finite number "
                    + ("greater than 0" if least == 0 else "that is not negative")
                    + f", not {_show(value)}"
                )
        self.max_age_s = max_age_s
        self.max_future_s = max_future_s
        self.names = frozenset(v.name for v in spec.gate_variables)
        self.fields = self.names | {TIMESTAMP}
        self.hidden = frozenset(v.name for v in spec.variables.values() if v.kind == "hidden")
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
        # an int given for a real is compared with the exact bounds (the float ones are exact
        # for floats only: an int such as 2**54 + 1 may lie between them and the true bound)
        self.real_bounds = {
            v.name: (v.lo, v.hi) for v in spec.gate_variables if v.type.kind is Kind.REAL
        }
        self._valid = _compile_checks(self.checks)

    def snapshot(self, state: object) -> tuple[dict[str, Any] | None, StateProblem | None]:
        """Read ``state`` once into a plain dict of exact values; (copy, problem).

        The copy is None when the state cannot be read as a mapping of string keys (then the
        problem says why); otherwise it holds every field read, numpy scalars converted, and
        the problem is the first one :meth:`check` finds in it (None for a valid shape and
        types; the clock-relative checks are :meth:`validate`'s).
        """
        if not isinstance(state, Mapping):
            return None, StateProblem(
                "not-a-mapping", None, f"the state must be a mapping, not {type(state).__name__}"
            )
        limit = len(self.names) + 3  # enough to name an extra field; more are not read
        if type(state) is dict and len(state) < limit:  # one C-level copy of a plain dict
            plain: dict[str, Any] = state.copy()
            for k, v in plain.items():
                if type(k) is not str:
                    return None, StateProblem(
                        "bad-key", None, f"state keys must be str, not {type(k).__name__}"
                    )
                if type(v) not in _EXACT_TYPES:
                    plain[k] = exact_value(v)
            return plain, None
        try:
            if isinstance(state, dict):  # the stored values, whatever __getitem__ says
                items = list(itertools.islice(dict.items(state), limit))
            else:
                items = list(itertools.islice(state.items(), limit))
        except Exception as exc:
            return None, StateProblem(
                "unreadable", None, f"the state cannot be read: {type(exc).__name__}"
            )
        copy: dict[str, Any] = {}
        for k, v in items:
            if type(k) is not str:
                return None, StateProblem(
                    "bad-key", None, f"state keys must be str, not {type(k).__name__}"
                )
            copy[k] = exact_value(v)
        if len(items) == limit:
            return copy, StateProblem(
                "extra-field", None, f"the state has more than {limit - 1} fields"
            )
        return copy, None

    def validate(self, state: object, now: float) -> StateProblem | None:
        """None when ``state`` is valid at time ``now``, else the first problem.

        ``state`` is read once (:meth:`snapshot`); prefer :meth:`check` on a snapshot when the
        copy is needed afterwards.
        """
        copy, problem = self.snapshot(state)
        if problem is not None or copy is None:
            return problem
        return self.check(copy, now)

    def check(self, state: dict[str, Any], now: float) -> StateProblem | None:
        """None when the snapshot ``state`` is valid at time ``now``, else the first problem."""
        keys = state.keys()
        if keys != self.fields:  # a set comparison: nothing is allocated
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
        if not self._valid(state):  # then the loop below says which field and why
            problem = self._field_problem(state)
            if problem is not None:
                return problem
        ts = state[TIMESTAMP]
        if type(ts) is not float and type(ts) is not int:
            return StateProblem(
                "wrong-type", TIMESTAMP, f"{TIMESTAMP} must be a number, not {type(ts).__name__}"
            )
        if not math.isfinite(ts):
            return StateProblem("not-finite", TIMESTAMP, f"{TIMESTAMP} is {ts}")
        if type(now) is not float or not math.isfinite(now):
            return StateProblem("bad-clock", TIMESTAMP, f"the gate's clock reads {now!r}")
        age = now - ts
        # The float difference is the exact one correctly rounded, so it can equal a limit
        # that the exact age passes (never cross it): only then is the exact age computed.
        if age >= self.max_age_s and (
            age > self.max_age_s or Fraction(now) - Fraction(ts) > Fraction(self.max_age_s)
        ):
            return StateProblem(
                "stale",
                TIMESTAMP,
                f"the state is {age:.3f} s old; at most {self.max_age_s} s allowed",
            )
        if age <= -self.max_future_s and (
            age < -self.max_future_s or Fraction(now) - Fraction(ts) < -Fraction(self.max_future_s)
        ):
            return StateProblem(
                "future", TIMESTAMP, f"the state is {-age:.3f} s in the future; clocks disagree"
            )
        return None

    def _field_problem(self, state: dict[str, Any]) -> StateProblem | None:
        """The first field of ``state`` (in the spec's order) with a wrong type or value."""
        for name, kind, a, b in self.checks:
            value = state[name]
            t = type(value)
            if kind == "real":
                if t is float:
                    if not (a <= value <= b):
                        if value != value:
                            return StateProblem("not-finite", name, f"{name} is NaN")
                        if value in (math.inf, -math.inf):
                            return StateProblem("not-finite", name, f"{name} is {value}")
                        return StateProblem(
                            "out-of-domain",
                            name,
                            f"{name} = {_show(value)} is outside {self.domains[name]}",
                        )
                elif t is int:
                    lo, hi = self.real_bounds[name]
                    if not (lo <= value <= hi):
                        return StateProblem(
                            "out-of-domain",
                            name,
                            f"{name} = {_show(value)} is outside {self.domains[name]}",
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
                        "out-of-domain",
                        name,
                        f"{name} = {_show(value)} is outside {self.domains[name]}",
                    )
            else:
                if t is not str or value not in a:
                    return StateProblem(
                        "out-of-domain",
                        name,
                        f"{name} = {_show(value)} is not one of {', '.join(b)}",
                    )
        return None


def check_lines(
    checks: tuple[tuple[str, str, Any, Any], ...], fail: str
) -> tuple[list[str], dict[str, object]]:
    """The field checks as generated statements on ``s``, each failing with ``return <fail>``.

    The same conditions as :meth:`StateValidator.check`'s loop: every field of its exact type
    and in its domain. Returns the lines (indented for a function body) and their constants.
    """
    lines: list[str] = []
    consts: dict[str, object] = {}
    for i, (name, kind, a, b) in enumerate(checks):
        key = repr(name)
        if kind == "bool":
            lines.append(f"    if type(s[{key}]) is not bool: return {fail}")
            continue
        lines.append(f"    v = s[{key}]")
        if kind == "enum":
            consts[f"_m{i}"] = a
            lines.append(f"    if type(v) is not str or v not in _m{i}: return {fail}")
            continue
        consts[f"_a{i}"], consts[f"_b{i}"] = a, b
        test = "type(v) is int" if kind == "int" else "(type(v) is float or type(v) is int)"
        lines.append(f"    if not ({test} and _a{i} <= v <= _b{i}): return {fail}")
    return lines, consts


def _compile_checks(
    checks: tuple[tuple[str, str, Any, Any], ...],
) -> Callable[[Mapping[str, Any]], bool]:
    """One generated function: True when every field has its exact type and is in its domain.

    The same conditions as :meth:`StateValidator.check`'s loop, in one pass with no loop or
    dispatch (the loop runs only to name a problem this finds).
    """
    lines, consts = check_lines(checks, "False")
    source = "\n".join(["def valid(s):", *lines, "    return True"]) + "\n"
    valid = define_function("valid", source, consts, label="state-check")
    return cast(Callable[[Mapping[str, Any]], bool], valid)
