"""The environment's per-cycle drift and the time section's rate must describe one world."""

from __future__ import annotations

from fractions import Fraction

import pytest

from medvla_safety.errors import SpecError
from medvla_safety.runtime.spec import load_spec, load_spec_text
from medvla_safety.runtime.spec.compiler.consistency import cycle_window_s, drift_bounds
from tests.conftest import SPEC_PATH

TEXT = SPEC_PATH.read_text()
CONSTANT = TEXT[TEXT.index("  alignment_drift_max_um:") : TEXT.index("  lateral_limit_um:")]


def with_drift(per_cycle: str) -> str:
    return TEXT.replace(CONSTANT, f"  alignment_drift_max_um: {{value: {per_cycle}, unit: um}}\n")


def test_a_per_cycle_drift_the_rate_rules_out_is_refused_at_its_rule() -> None:
    # the figure shipped before: 5 um per cycle, where 0.1 um/s over 4.35 s allows 0.435
    text = with_drift("5.0")
    with pytest.raises(SpecError) as err:
        load_spec_text(text, "spec.yaml")
    issues = err.value.issues
    assert [i.message.split("'")[1] for i in issues] == ["alignment-drift-x", "alignment-drift-y"]
    lines = [i.line for i in issues]
    assert all(n and "rule: abs(next(true_err_" in text.splitlines()[n - 1] for n in lines)
    assert "drift 5 per cycle" in issues[0].message and "at most 0.435" in issues[0].message
    assert "4.35 s" in issues[0].message


def test_the_bound_is_exact_at_rate_times_the_longest_cycle() -> None:
    # 0.435 = 0.1 x (3 + 0.1 + 1.25) exactly: accepted; a hair above it: refused
    spec = load_spec_text(with_drift("0.435"))
    (bx, by) = drift_bounds(spec)
    assert bx.per_cycle == bx.allowed == Fraction(87, 200) and by.consistent
    assert spec.timing is not None and cycle_window_s(spec.timing) == Fraction(87, 20)
    with pytest.raises(SpecError, match="alignment-drift-x"):
        load_spec_text(with_drift("0.43500000000000000001"))


def test_a_longer_insertion_or_a_faster_rate_admits_more_per_cycle() -> None:
    text = with_drift("0.6")
    with pytest.raises(SpecError):
        load_spec_text(text)
    longer = text.replace("    INSERT: 1.25 ", "    INSERT: 2.9 ")  # 0.1 x 6.0 = 0.6
    assert drift_bounds(load_spec_text(longer))[0].allowed == Fraction(3, 5)


def test_a_hidden_variable_the_time_section_keeps_still_may_not_drift_per_cycle() -> None:
    text = with_drift("0.435").replace("    true_err_y_um: 0.1\n  duration_s", "  duration_s")
    with pytest.raises(SpecError) as err:
        load_spec_text(text)
    (issue,) = [i for i in err.value.issues if "environment rule" in i.message]
    assert "alignment-drift-y" in issue.message and "not in time.drift_per_s" in issue.message


def test_the_shipped_spec_is_one_set_of_assumptions() -> None:
    spec = load_spec("electrode-implantation-v1")
    bounds = drift_bounds(spec)
    assert {b.variable for b in bounds} == {"true_err_x_um", "true_err_y_um"}
    assert all(b.consistent for b in bounds)
