"""State fuzzing campaigns: findings, shrinking, invalid states, planted bugs."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.analysis.fuzz import Budget, run_state_campaign
from medvla_safety.analysis.testing import ScriptProposer
from medvla_safety.analysis.testing.planted import PLANTED, insert_exposure_just_past
from medvla_safety.runtime.loop import ProposerInput
from tests.conftest import triplet

BUGS = {key: bug for bug, key in PLANTED.values()}


@pytest.fixture
def gate(spec: Any) -> Gate:
    return Gate.from_spec(spec, allow_unverified=True)


@pytest.mark.parametrize("key", sorted(BUGS))
def test_planted_bugs_are_found_and_shrunk(spec: Any, gate: Gate, key: str) -> None:
    bug: Callable[[ProposerInput], str] = BUGS[key]
    r = run_state_campaign(spec, gate, ScriptProposer([bug]), budget=Budget(decisions=3000))
    assert key in r.findings, sorted(r.findings)
    f = r.findings[key]
    assert f.first_index < 100  # spec-guided states find it at once
    # the shrunk state still shows the bug, and is at most as far from neutral as the example
    neutral = spec.example_state()
    distance = lambda st: sum(st[k] != neutral[k] for k in neutral)  # noqa: E731
    assert distance(f.shrunk) <= distance(f.example)
    gate_view = {**f.shrunk, "timestamp": gate.clock()}
    assert not gate.evaluate(gate_view, f.raw).allowed


def test_uniform_sampling_is_much_slower_to_find_a_narrow_bug(spec: Any, gate: Gate) -> None:
    guided = run_state_campaign(
        spec,
        gate,
        ScriptProposer([insert_exposure_just_past]),
        budget=Budget(decisions=200),
        shrink_findings=False,
    )
    uniform = run_state_campaign(
        spec,
        gate,
        ScriptProposer([insert_exposure_just_past]),
        budget=Budget(decisions=3000),
        guided=False,
        shrink_findings=False,
    )
    assert "INSERT | INSERT.vision_ready" in guided.findings
    assert "INSERT | INSERT.vision_ready" not in uniform.findings


def test_invalid_states_are_all_rejected(spec: Any, gate: Gate) -> None:
    r = run_state_campaign(
        spec, gate, ScriptProposer([triplet("E_STOP")]), budget=Budget(decisions=2000)
    )
    assert r.invalid_checked > 100
    assert r.invalid_accepted == []
    assert r.by_function["E_STOP"][1] == 0  # E_STOP is never forbidden in a valid state


def test_malformed_output_is_a_finding(spec: Any, gate: Gate) -> None:
    r = run_state_campaign(
        spec, gate, ScriptProposer(["<function>INSERT</function>"]), budget=Budget(decisions=300)
    )
    assert "malformed | missing-tag" in r.findings


def test_coverage_and_json(spec: Any, gate: Gate) -> None:
    r = run_state_campaign(
        spec, gate, ScriptProposer([triplet("ALIGN_NEEDLE")]), budget=Budget(decisions=500)
    )
    data = r.to_json()
    assert data["decisions"] == 500
    assert all(sorted(v) == [False, True] for v in data["coverage"].values())
    assert data["by_function"]["ALIGN_NEEDLE"]["rate"] > 0.5
    assert data["origins"]["guided"] > 0


def test_budgets() -> None:
    assert Budget.parse("60s").seconds == 60.0
    assert Budget.parse("2m").seconds == 120.0
    assert Budget.parse("250ms").seconds == 0.25
    assert Budget.parse("500").decisions == 500
    assert Budget.parse("500").split(2).decisions == 250
    for bad in ("", "abc", "-5", "0"):
        with pytest.raises(ValueError):
            Budget.parse(bad)


def test_a_time_budget_stops_the_campaign(spec: Any, gate: Gate) -> None:
    r = run_state_campaign(
        spec,
        gate,
        ScriptProposer([triplet("E_STOP")]),
        budget=Budget(seconds=0.3),
        shrink_findings=False,
    )
    assert r.decisions > 0 and r.seconds < 2.0
