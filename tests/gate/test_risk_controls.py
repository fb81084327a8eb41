"""Risk controls the assurance case found no test for, checked at the gate (``Gate.check``).

Each test names the property it verifies, so the traceability matrix and the assurance case
find it (its junit outcome is the evidence of the tests goal).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from medvla_safety import Gate
from tests.conftest import ready_state, triplet


@pytest.fixture
def gate(spec: Any) -> Iterator[Gate]:
    g = Gate.from_spec(spec, allow_unverified=True)
    yield g
    g.close()


@pytest.mark.parametrize(
    "unready",
    [
        {"camera_ok": False},
        {"exposure": 0.2},
        {"exposure": 0.8},
        {"focus": 0.3},
        {"range_initialized": False},
    ],
)
def test_align_only_with_vision_and_range(gate: Gate, unready: dict[str, Any]) -> None:
    """align-only-with-vision-and-range: ALIGN_NEEDLE moves the stage only when vision is ready
    and the working range initialised."""
    refused = gate.check(ready_state(**unready), triplet("ALIGN_NEEDLE"))
    assert not refused.allowed
    assert [r.check for r in refused.reasons] == ["guard"]
    assert refused.reasons[0].clause is not None
    assert refused.reasons[0].clause.startswith("ALIGN_NEEDLE.")


def test_align_is_allowed_when_vision_and_range_are_ready(gate: Gate) -> None:
    """align-only-with-vision-and-range holds without forbidding the function outright."""
    assert gate.check(ready_state(), triplet("ALIGN_NEEDLE")).allowed


def test_insert_at_most_once(gate: Gate) -> None:
    """insert-at-most-once: after the electrode is placed, INSERT is never allowed again."""
    first = gate.check(ready_state(), triplet("INSERT"))
    assert first.allowed
    controlled = gate.controlled
    assert controlled["inserted"] is True
    again = gate.check(ready_state(**controlled), triplet("INSERT"))
    assert not again.allowed
    assert any(r.check == "guard" for r in again.reasons)
