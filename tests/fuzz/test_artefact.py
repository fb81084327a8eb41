"""fuzz.json is one typed artefact; its gate verdict is computed once."""

from __future__ import annotations

from typing import Any

import pytest

from medvla_safety.analysis.fuzz import FuzzArtefact

SPEC = {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64}


@pytest.mark.parametrize(
    ("doc", "failed"),
    [
        ({}, False),
        ({"states": {"invalid_states": {"checked": 5, "accepted": []}}}, False),
        ({"states": {"invalid_states": {"checked": 5, "accepted": [{"state": {}}]}}}, True),
        ({"scenarios": {"episodes": 3, "unsafe_executed": []}}, False),
        ({"scenarios": {"episodes": 3, "unsafe_executed": [{"cycle": 1}]}}, True),
    ],
)
def test_gate_failed_is_the_one_verdict(doc: dict[str, Any], failed: bool) -> None:
    art = FuzzArtefact.model_validate({"spec": SPEC, "policy": {}, "seed": 0, **doc})
    assert art.gate_failed is failed


def test_unknown_keys_survive_a_round_trip() -> None:
    art = FuzzArtefact.model_validate({"spec": SPEC, "seed": 1, "future_key": [1, 2]})
    again = FuzzArtefact.model_validate(art.model_dump(mode="json"))
    assert again == art and again.model_dump()["future_key"] == [1, 2]
