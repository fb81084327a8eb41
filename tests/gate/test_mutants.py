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
