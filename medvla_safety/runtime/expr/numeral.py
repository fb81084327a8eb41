"""Numerals read exactly from their source text, within the range the runtime can hold.

A numeral means the number written: ``8.00000000000000000001`` is that rational, not the float
8 a YAML or JSON reader would make of it, and ``0.35`` is 7/20. The gate compares floats
against the spec's constants (rounding each in the direction that keeps the comparison exact,
see :mod:`medvla_safety.runtime.expr.compile`), so a numeral must be finite and at most the largest
float in magnitude: ``.inf``, ``.nan`` and ``1e400`` are refused with a reason, and so is an
exponent whose value would take long to compute (``1e999999999``).

Example:
    >>> exact_numeral("8.00000000000000000001") > 8
    True
    >>> exact_numeral("0.35")
    Fraction(7, 20)
    >>> exact_numeral("1e400")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    medvla_safety.runtime.expr.numeral.NumeralError: 1e400 is larger in magnitude than the ...
"""

from __future__ import annotations

import re
import sys
from fractions import Fraction
from typing import Final

__all__ = ["MAX_EXPONENT", "MAX_MAGNITUDE", "NumeralError", "check_magnitude", "exact_numeral"]

MAX_MAGNITUDE: Final = Fraction(sys.float_info.max)
"""The largest magnitude a numeral may have: the largest finite float."""

MAX_EXPONENT: Final = 400
"""The largest decimal exponent written (``1e400`` is refused by magnitude; beyond this the
value is not even computed)."""

MAX_DIGITS: Final = 1000
"""The most digits a numeral may have."""

_DECIMAL: Final = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


class NumeralError(ValueError):
    """A numeral that is malformed, not finite, or out of the runtime's range."""


def check_magnitude(value: int | Fraction, text: str) -> int | Fraction:
    """``value`` when its magnitude is at most the largest float, else :class:`NumeralError`."""
    if not -MAX_MAGNITUDE <= value <= MAX_MAGNITUDE:
        raise NumeralError(f"{text} is larger in magnitude than the largest float")
    return value


def exact_numeral(text: str) -> int | Fraction:
    """The exact value of a decimal numeral (``12``, ``-0.35``, ``1.5e-3``; ``_`` separators).

    Whole numbers without a point or exponent are ``int``; others are ``Fraction`` (an
    integral one stays a ``Fraction``, so its type is real).

    Raises:
        NumeralError: For infinity or NaN (``.inf``, ``.nan``), a malformed numeral, too many
            digits, an exponent beyond :data:`MAX_EXPONENT`, or a magnitude beyond the
            largest float.
    """
    cleaned = text.strip().replace("_", "")
    lowered = cleaned.lower().lstrip("+-")
    if lowered in (".inf", "inf", "infinity", ".nan", "nan"):
        raise NumeralError(f"{text} is not a finite number")
    if not _DECIMAL.fullmatch(cleaned):
        raise NumeralError(f"{text!r} is not a decimal number")
    mantissa, _, exponent = cleaned.lower().partition("e")
    if sum(ch.isdigit() for ch in mantissa) > MAX_DIGITS:
        raise NumeralError(f"{text[:20]}… has more than {MAX_DIGITS} digits")
    if exponent and abs(int(exponent)) > MAX_EXPONENT:
        raise NumeralError(f"{text} has an exponent beyond ±{MAX_EXPONENT}")
    value: int | Fraction = (
        int(mantissa) if not exponent and "." not in mantissa else Fraction(cleaned)
    )
    return check_magnitude(value, text)
