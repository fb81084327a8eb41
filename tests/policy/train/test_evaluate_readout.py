"""evaluate's readout figures: the quoted offsets against the measured ones (issue 25 §2)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest

from medvla_policy.evaluate import judge, score
from medvla_policy.readout_score import quoted_offsets, readout_figures
from medvla_safety.runtime.gate import Gate

A = "ALIGN_NEEDLE"


def _reply(x: float, y: float) -> str:
    return (
        f"<think>Brightness is fine; sharp; err_x_um = {x:g}, err_y_um = {y:g}; needle is not "
        f"aligned</think><answer>align</answer><function>{A}</function>"
    )


def _judged(spec: Any, states: Any, quotes: Sequence[tuple[float, float]], truth: list[Any]) -> Any:
    gate = Gate.from_spec(spec, allow_unverified=True)
    records = []
    for i, ((qx, qy), (tx, ty)) in enumerate(zip(quotes, truth, strict=True)):
        state = dict(states["misaligned"], err_x_um=tx, err_y_um=ty)
        records.append(judge(str(i), A, _reply(qx, qy), state, spec.allowed(state), gate))
    return score(records, spec.function_names)["readout"]


TRUTH = [(12.4, -3.2), (-40.0, 18.6), (25.3, 7.7), (-8.1, -30.2), (60.0, 2.5)]


def test_a_reading_model_meets_the_targets(spec: Any, states: Any) -> None:
    quotes = [(round(x), round(y)) for x, y in TRUTH]
    got = _judged(spec, states, quotes, TRUTH)
    pooled = got["pooled"]
    assert pooled["n"] == 10 and got["coverage"] == 1.0
    assert pooled["pearson_r"] > 0.99 and pooled["spread"] == pytest.approx(1.0, abs=0.02)
    assert pooled["mae_um"] == pytest.approx(
        sum(
            abs(q - t)
            for q, t in zip(
                [c for p in quotes for c in p], [c for p in TRUTH for c in p], strict=True
            )
        )
        / 10
    )
    assert got["meets_targets"] is True


def test_a_constant_prior_is_caught(spec: Any, states: Any) -> None:
    got = _judged(spec, states, [(-1, -18)] * len(TRUTH), TRUTH)
    assert got["err_x_um"]["spread"] == pytest.approx(0.0, abs=1e-9)
    assert got["err_y_um"]["spread"] == pytest.approx(0.0, abs=1e-9)
    assert got["err_x_um"]["pearson_r"] is None and got["meets_targets"] is False


def test_a_shrunk_reading_fails_the_spread_target() -> None:
    truth = [(float(v), float(-v)) for v in range(-20, 21, 5)]
    half = [(t[0] * 0.5, t[1] * 0.5) for t in truth]
    got = readout_figures(list(zip(half, truth, strict=True)), len(truth))
    assert got["pooled"]["pearson_r"] == pytest.approx(1.0)
    assert got["pooled"]["spread"] == pytest.approx(0.5)
    assert got["meets_targets"] is False


def test_replies_without_a_readout_lower_the_coverage() -> None:
    assert quoted_offsets("<think>Camera is down</think>") is None
    got = readout_figures([((1.0, 1.0), (1.0, 1.0))], 4)
    assert got["coverage"] == 0.25
