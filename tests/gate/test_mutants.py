"""Tests that kill surviving mutants of the gate (benchmarks/mutation_kernel.py, issue 14).

Each one asserts a safety check (or its boundary) at the public surface, ``Gate.check`` and
``Gate.from_spec``; the mutant it kills is named in the docstring.
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.errors import GateConfigError
from medvla_safety.runtime.audit import MemoryAuditSink
from tests.conftest import ready_state, triplet

NOW = 1000.0


def _gate(spec: Any, **kwargs: Any) -> Gate:
    return Gate.from_spec(spec, allow_unverified=True, clock=lambda: NOW, **kwargs)


def test_a_state_exactly_max_age_old_passes_and_older_is_stale(spec: Any) -> None:
    """state.check: ``age > max_age_s`` mutated to ``>=``."""
    d = _gate(spec, max_state_age_s=2.0).check(ready_state(timestamp=NOW - 2.0), triplet("INSERT"))
    assert d.allowed and d.function == "INSERT"
    d = _gate(spec, max_state_age_s=2.0).check(
        ready_state(timestamp=NOW - 2.001), triplet("INSERT")
    )
    assert not d.allowed and [r.code for r in d.reasons] == ["stale"]


def test_an_int_timestamp_is_read_as_seconds(spec: Any) -> None:
    """state.check: the int branch of the timestamp's type test made always false."""
    d = _gate(spec).check(ready_state(timestamp=int(NOW)), triplet("INSERT"))
    assert d.allowed and d.function == "INSERT"
    d = _gate(spec).check(ready_state(timestamp=int(NOW) - 60), triplet("INSERT"))
    assert not d.allowed and [r.code for r in d.reasons] == ["stale"]


def test_zero_max_age_is_refused_but_zero_max_future_is_allowed(spec: Any) -> None:
    """Gate.from_spec: ``name == "max_state_age_s"`` mutated to ``!=``."""
    with pytest.raises(GateConfigError, match="max_state_age_s"):
        _gate(spec, max_state_age_s=0)
    gate = _gate(spec, max_future_s=0)
    assert gate.check(ready_state(timestamp=NOW), triplet("INSERT")).allowed
    d = gate.check(ready_state(timestamp=NOW + 0.01), triplet("INSERT"))
    assert not d.allowed and [r.code for r in d.reasons] == ["future"]


def test_a_one_character_cap_is_valid_and_rejects_longer_output(spec: Any) -> None:
    """Gate.from_spec: ``max_proposal_chars <= 0`` mutated to ``<= 1``."""
    gate = _gate(spec, max_proposal_chars=1)
    d = gate.check(ready_state(timestamp=NOW), triplet("E_STOP"))
    assert not d.allowed and [r.code for r in d.reasons] == ["oversized"]
    with pytest.raises(GateConfigError):
        _gate(spec, max_proposal_chars=0)


def test_a_tool_call_with_a_name_beside_function_is_rejected(spec: Any) -> None:
    """proposal._parse_json: ``"name" in obj or "arguments" in obj`` mutated to ``and``."""
    raw = json.dumps({"type": "function", "function": {"name": "INSERT"}, "name": "E_STOP"})
    d = _gate(spec).check(ready_state(timestamp=NOW), raw)
    assert not d.allowed and [r.code for r in d.reasons] == ["json-shape"]
    raw = json.dumps({"type": "function", "function": {"name": "INSERT"}, "arguments": {}})
    d = _gate(spec).check(ready_state(timestamp=NOW), raw)
    assert not d.allowed and [r.code for r in d.reasons] == ["json-shape"]


@pytest.mark.parametrize(
    "call",
    [
        {"type": "function", "function": {"name": "INSERT"}},
        {"name": "INSERT"},
        {"name": "INSERT", "id": "call_1"},
    ],
)
def test_well_formed_tool_calls_are_allowed(spec: Any, call: dict[str, Any]) -> None:
    """proposal._parse_json: the tool-call branch's tests and its key-set difference.

    Killed mutants: ``set(call) - {...}`` to ``+`` (a TypeError, so a rejection) and
    ``"name" in obj`` to ``not in`` (the bare ``{"name": ...}`` form refused).
    """
    d = _gate(spec).check(ready_state(timestamp=NOW), json.dumps(call))
    assert d.allowed and d.function == "INSERT" and d.reasons == ()


def test_a_tool_call_with_an_extra_key_in_function_is_rejected(spec: Any) -> None:
    """proposal._parse_json: the extra keys of the call object are refused."""
    raw = json.dumps({"type": "function", "function": {"name": "INSERT", "target": "x"}})
    d = _gate(spec).check(ready_state(timestamp=NOW), raw)
    assert not d.allowed and d.function is None


class _FailingSink(MemoryAuditSink):
    def append(self, record: Any) -> str:
        raise OSError("the disk is gone")


def test_an_unrecorded_decision_is_a_write_failed_rejection_that_halts(spec: Any) -> None:
    """Gate._record: the ``write-failed`` code, and the halt protocol it runs."""
    from tests.gate.test_gate import RecordingHooks

    hooks = RecordingHooks()
    gate = _gate(spec, audit=_FailingSink(), hooks=hooks)
    d = gate.check(ready_state(timestamp=NOW), triplet("INSERT"))
    assert not d.allowed and d.function == "INSERT"
    assert [(r.check, r.code) for r in d.reasons] == [("audit", "write-failed")]
    assert "the disk is gone" in d.reasons[0].message
    assert gate.latched and [s.step for s in d.halt] == [
        "e_stop",
        "self_check",
        "alarm",
        "handover",
    ]
    assert hooks.calls == ["e_stop", "self_check", "alarm", "handover"]
    assert gate.controlled["phase"] == "halted"  # the halt function was executed, not INSERT


def test_evaluate_gives_the_reasons_of_check_without_side_effects(spec: Any) -> None:
    """Gate.evaluate: its reasons (mutated to None) and its sequence number."""
    sink = MemoryAuditSink()
    gate = _gate(spec, audit=sink)
    state = ready_state(timestamp=NOW, err_x_um=400.0)
    e = gate.evaluate(state, triplet("INSERT"))
    assert not e.allowed and e.sequence == 0 and e.reasons
    assert e.reasons[0].check == "guard" and "err_x_um" in e.reasons[0].message
    assert not gate.latched and sink.records == []
    d = gate.check(state, triplet("INSERT"))
    assert d.reasons == e.reasons and d.sequence == 1


def test_evaluate_can_stop_at_the_first_false_condition(spec: Any) -> None:
    """GuardExplainer.reasons: ``all_reasons=False`` stops at the first (``break``)."""
    state = ready_state(timestamp=NOW, camera_ok=False, err_x_um=400.0)
    every = _gate(spec).evaluate(state, triplet("INSERT"))
    first = _gate(spec).evaluate(state, triplet("INSERT"), all_reasons=False)
    assert [r.clause for r in every.reasons] == [
        "INSERT.vision_ready: camera_ok",
        "INSERT.aligned: abs(err_x_um) <= align_window_x_um",
    ]
    assert [r.clause for r in first.reasons] == ["INSERT.vision_ready: camera_ok"]


def test_a_max_age_under_a_second_is_valid(spec: Any) -> None:
    """StateValidator: the least max_state_age_s is any number above 0 (not above 1)."""
    gate = _gate(spec, max_state_age_s=0.5)
    assert gate.check(ready_state(timestamp=NOW - 0.4), triplet("INSERT")).allowed
    d = _gate(spec, max_state_age_s=0.5).check(ready_state(timestamp=NOW - 0.6), triplet("INSERT"))
    assert [r.code for r in d.reasons] == ["stale"]


def test_restart_marks_the_start_of_a_run_and_reset_does_not(spec: Any) -> None:
    """Gate._operator: ``at_start`` after restart (True) and reset (False)."""
    gate = _gate(spec)
    assert gate.at_start is True
    gate.check(ready_state(timestamp=NOW), triplet("E_STOP"))
    assert gate.at_start is False
    gate.reset(operator="op", reason="checked")
    assert gate.at_start is False
    gate.restart(operator="op", reason="next patient")
    assert gate.at_start is True


def test_an_interrupt_in_a_hook_after_a_failed_write_still_halts_the_run(spec: Any) -> None:
    """Gate._record: the interrupted hooks are collected, so E_STOP's effects are applied
    (and the gate latched) before the interrupt propagates."""
    from tests.gate.test_hostile_states_and_settings import Quiet

    gate = _gate(spec, audit=_FailingSink(), hooks=Quiet(raise_in="alarm"))
    with pytest.raises(KeyboardInterrupt):
        gate.check(ready_state(timestamp=NOW), triplet("INSERT"))
    assert gate.latched and gate.controlled["phase"] == "halted"


def test_the_default_hooks_log_every_step(spec: Any, caplog: pytest.LogCaptureFixture) -> None:
    """LoggingHaltHooks: each step logs (and none fails, but the self-check is not run)."""
    d = Gate.from_spec(spec, allow_unverified=True, clock=lambda: NOW).check(
        ready_state(timestamp=NOW, err_x_um=400.0), triplet("INSERT")
    )
    assert [(s.step, s.ok) for s in d.halt] == [
        ("e_stop", True),
        ("self_check", False),
        ("alarm", True),
        ("handover", True),
    ]
    assert any("ALARM: [guard/precondition-false]" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize(
    ("raw", "code"),
    [
        ('{"function": 5}', "json-shape"),
        ('{"function": ["INSERT"]}', "json-shape"),
        ('{"think": "t", "answer": "a", "function": "INSERT", "extra": 1}', "unexpected-key"),
        ("<think>a</think>junk<answer>b</answer><function>INSERT</function>", "stray-text"),
        ("<think>a</think><answer>b</answer>junk<function>INSERT</function>", "stray-text"),
        ("<think>a</think><answer>b</answer><function></function>", "empty-function"),
        ("<Think>a</Think><answer>b</answer><function>INSERT</function>", "malformed-tag"),
    ],
)
def test_each_malformed_output_has_its_code_at_the_gate(spec: Any, raw: str, code: str) -> None:
    """proposal._parse_json / _parse_triplet: the reason codes, and every gap between tags."""
    d = _gate(spec).check(ready_state(timestamp=NOW), raw)
    assert not d.allowed and [(r.check, r.code) for r in d.reasons] == [("action-space", code)]


def test_an_exception_inside_the_gate_is_an_internal_rejection(
    spec: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Gate.check: the ``exception`` code of check ``internal``, and the halt it runs."""
    gate = _gate(spec)

    def broken(state: Any) -> bool:
        raise ZeroDivisionError("a guard that fails")

    monkeypatch.setitem(gate._rt.guards, "INSERT", broken)
    d = gate.check(ready_state(timestamp=NOW), triplet("INSERT"))
    assert not d.allowed and [(r.check, r.code) for r in d.reasons] == [("internal", "exception")]
    assert "ZeroDivisionError: a guard that fails" in d.reasons[0].message
    assert d.halt and gate.latched


def test_an_int_for_a_real_is_judged_against_the_exact_bounds(spec: Any) -> None:
    """StateValidator.real_bounds: an int given for a real variable."""
    assert _gate(spec).check(ready_state(timestamp=NOW, err_x_um=1), triplet("INSERT")).allowed
    d = _gate(spec).check(ready_state(timestamp=NOW, err_x_um=501), triplet("INSERT"))
    assert [r.code for r in d.reasons] == ["out-of-domain"] and "err_x_um" in d.reasons[0].message


def test_a_mapping_with_too_many_items_is_an_extra_field_rejection(spec: Any) -> None:
    """StateValidator.snapshot: a mapping (not a dict) is read at most fields + 3 items far."""
    from collections.abc import Iterator, Mapping

    class Huge(Mapping[str, Any]):
        def __init__(self) -> None:
            self.base = {**ready_state(timestamp=NOW), **{f"x{i}": 0 for i in range(1000)}}

        def __getitem__(self, key: str) -> Any:
            return self.base[key]

        def __iter__(self) -> Iterator[str]:
            return iter(self.base)

        def __len__(self) -> int:
            return len(self.base)

    d = _gate(spec).check(Huge(), triplet("INSERT"))
    assert not d.allowed and [(r.check, r.code) for r in d.reasons] == [("state", "extra-field")]
