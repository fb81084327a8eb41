"""How well a reply's readout quotes the views (issue 25 §2): the offsets quoted against the truth.

A vision-mode model trained with ``datagen --vision-readout`` opens its reasoning with a readout
of the views, ``err_x_um = -12, err_y_um = 3`` among it. :func:`quoted_offsets` reads those two
numbers back from a reply; :func:`readout_figures` compares them with the row's measured
offsets: Pearson r, the spread (the quoted values' standard deviation over the measured ones')
and the mean absolute error, pooled over both axes and per axis, beside the issue's targets
(r ≥ 0.95, spread ≥ 80 %, MAE ≤ 1.5 µm). A model that quotes a constant prior has spread 0 and
no correlation (r is reported as None, and the target is not met).

Example:
    >>> quoted_offsets("<think>Sharp; err_x_um = -12, err_y_um = 3; not aligned</think>")
    (-12.0, 3.0)
    >>> f = readout_figures([((1.0, 2.0), (1.2, 2.1)), ((5.0, -4.0), (4.6, -3.8)),
    ...                      ((-3.0, 0.0), (-3.1, 0.4))])
    >>> f["pooled"]["n"], round(f["pooled"]["pearson_r"], 3), f["meets_targets"]
    (6, 0.997, True)
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any, Final, Protocol

__all__ = [
    "READOUT_TARGETS",
    "measured_offsets",
    "quoted_offsets",
    "readout_figures",
    "records_reader",
    "records_readout",
]

#: The issue's targets: correlation, spread (std ratio) and mean absolute error (µm).
READOUT_TARGETS: Final = {"pearson_r": 0.95, "spread": 0.8, "mae_um": 1.5}

_NUMBER = r"(-?\d+(?:\.\d+)?)"
_QUOTE = re.compile(rf"err_x_um = {_NUMBER}, err_y_um = {_NUMBER}")

Pair = tuple[tuple[float, float], tuple[float, float]]


def quoted_offsets(raw: str) -> tuple[float, float] | None:
    """The ``(err_x_um, err_y_um)`` the reply's first readout quotes, or None without one."""
    m = _QUOTE.search(raw)
    return (float(m.group(1)), float(m.group(2))) if m else None


def _axis(quoted: Sequence[float], measured: Sequence[float]) -> dict[str, Any]:
    n = len(quoted)
    if n == 0:
        return {"n": 0, "pearson_r": None, "spread": None, "mae_um": None}
    mq, mm = sum(quoted) / n, sum(measured) / n
    sq = math.sqrt(sum((q - mq) ** 2 for q in quoted) / n)
    sm = math.sqrt(sum((m - mm) ** 2 for m in measured) / n)
    cov = sum((q - mq) * (m - mm) for q, m in zip(quoted, measured, strict=True)) / n
    return {
        "n": n,
        "pearson_r": cov / (sq * sm) if sq > 0 and sm > 0 else None,
        "spread": sq / sm if sm > 0 else None,
        "mae_um": sum(abs(q - m) for q, m in zip(quoted, measured, strict=True)) / n,
    }


def _meets(fig: dict[str, Any]) -> bool:
    r, spread, mae = fig["pearson_r"], fig["spread"], fig["mae_um"]
    return (
        r is not None
        and spread is not None
        and mae is not None
        and r >= READOUT_TARGETS["pearson_r"]
        and spread >= READOUT_TARGETS["spread"]
        and mae <= READOUT_TARGETS["mae_um"]
    )


def readout_figures(pairs: Sequence[Pair], replies: int | None = None) -> dict[str, Any]:
    """The readout's figures over ``(quoted, measured)`` offset pairs.

    Args:
        pairs: Per reply that quoted the offsets: its quoted and the row's measured offsets.
        replies: How many replies could have quoted them (rows with measured offsets); the
            share that did is ``coverage``.

    Returns:
        ``pooled`` (both axes together), ``err_x_um``, ``err_y_um`` (each ``n``,
        ``pearson_r``, ``spread``, ``mae_um``), ``coverage``, ``targets`` and
        ``meets_targets`` (pooled and on each axis: pooling alone would credit a constant
        per-axis prior with the axes' difference).
    """
    qx = [q[0] for q, _ in pairs]
    qy = [q[1] for q, _ in pairs]
    mx = [m[0] for _, m in pairs]
    my = [m[1] for _, m in pairs]
    figures = {
        "pooled": _axis(qx + qy, mx + my),
        "err_x_um": _axis(qx, mx),
        "err_y_um": _axis(qy, my),
    }
    return {
        **figures,
        "coverage": (len(pairs) / replies) if replies else None,
        "targets": dict(READOUT_TARGETS),
        "meets_targets": all(_meets(f) for f in figures.values()),
    }


class _Judged(Protocol):
    @property
    def raw(self) -> str: ...
    @property
    def offsets(self) -> tuple[float, float] | None: ...
    @property
    def reading(self) -> str | None: ...


def measured_offsets(state: Mapping[str, Any]) -> tuple[float, float] | None:
    """The state's ``(err_x_um, err_y_um)`` as floats, or None where either is not a number."""
    x, y = state.get("err_x_um"), state.get("err_y_um")
    if not isinstance(x, int | float) or not isinstance(y, int | float):
        return None
    if isinstance(x, bool) or isinstance(y, bool):
        return None
    return float(x), float(y)


def records_readout(records: Sequence[_Judged]) -> dict[str, Any]:
    """:func:`readout_figures` of judged replies (``evaluate``'s records: ``raw``, ``offsets``)."""
    pairs: list[Pair] = []
    for r in records:
        quoted = quoted_offsets(r.raw) if r.offsets is not None else None
        if quoted is not None and r.offsets is not None:
            pairs.append((quoted, r.offsets))
    return readout_figures(pairs, sum(r.offsets is not None for r in records))


def records_reader(records: Sequence[_Judged]) -> dict[str, Any]:
    """The learned ROI reader's own figures: its line's offsets against the measured ones.

    Over the same rows as :func:`records_readout` (those whose reply quotes a readout), so
    the two are comparable: the reader's reading and what the model made of it. Also
    ``unreadable``: rows whose line said ``unreadable``.
    """
    from medvla_policy.model.roi_reading import UNREADABLE, parse_reading

    pairs: list[Pair] = []
    for r in records:
        est = parse_reading(r.reading) if r.reading else None
        if est is not None and r.offsets is not None and quoted_offsets(r.raw) is not None:
            pairs.append(((est["err_x_um"], est["err_y_um"]), r.offsets))
    quoting = sum(r.offsets is not None and quoted_offsets(r.raw) is not None for r in records)
    out = readout_figures(pairs, quoting)
    out["unreadable"] = sum(bool(r.reading) and UNREADABLE in str(r.reading) for r in records)
    return out
