"""A small spec for MountainCar, the stock Gymnasium environment the adapters are tested on."""

from __future__ import annotations

from typing import Any

FUNCTIONS = ("PUSH_LEFT", "COAST", "PUSH_RIGHT")
"""MountainCar's actions 0 (push left), 1 (coast) and 2 (push right), as the spec names them."""


def mountaincar_doc(left_edge: float = -1.1, *, duration_s: float | None = None) -> dict[str, Any]:
    """The car may be pushed towards an edge only while inside it; HOLD (the halt) is always on."""
    doc: dict[str, Any] = {
        "schema_version": 2,
        "id": "mountaincar-edge-v1",
        "version": "1.0.0",
        "title": "MountainCar pushed only inside its edges (test task)",
        "task": {"halt": "HOLD", "goal": "PUSH_RIGHT", "instructions": ["Reach the flag."]},
        "constants": {"left_edge": {"value": left_edge}, "right_edge": {"value": 0.5}},
        "state": {  # wider than the env's float32 bounds: a float32 0.07 is above 0.07
            "position": {"type": "real", "range": [-2.0, 1.0]},
            "velocity": {"type": "real", "range": [-1.0, 1.0]},
        },
        "functions": {
            "PUSH_LEFT": {"category": "action_execution", "requires": ["position > left_edge"]},
            "COAST": {"category": "action_execution", "requires": "true"},
            "PUSH_RIGHT": {"category": "action_execution", "requires": ["position < right_edge"]},
            "HOLD": {"category": "safety_control", "requires": "true"},
        },
        "properties": [
            {
                "id": "left-only-inside",
                "kind": "action",
                "function": "PUSH_LEFT",
                "only_if": "position > left_edge",
            },
            {
                "id": "right-only-inside",
                "kind": "action",
                "function": "PUSH_RIGHT",
                "only_if": "position < right_edge",
            },
        ],
    }
    if duration_s is not None:
        doc["time"] = {
            "max_state_age_s": 5.0,
            "duration_s": {name: duration_s for name in FUNCTIONS},
        }
    return doc
