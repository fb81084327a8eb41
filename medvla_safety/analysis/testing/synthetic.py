"""Synthetic specs of any size, for scaling benchmarks and prover tests.

A spec with ``n`` functions has ``n`` observed real variables and ``n`` observed flags, an
E-stop latch, a round counter and the same kinds of property as the implantation spec.
"""

from __future__ import annotations

from typing import Any

__all__ = ["synthetic_spec"]


def synthetic_spec(n: int, *, rounds: int = 8) -> dict[str, Any]:
    """The document of a synthetic spec with ``n`` functions (plus E_STOP) and ``2n`` inputs.

    Function ``F{i}`` needs flag ``b{i}`` and ``x{i}`` within its bounds, and moves ``x{i+1}``
    anywhere; its action property says it runs only with ``x{i}`` inside ``[lo, hi]``.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> load_spec(synthetic_spec(3)).function_names
        ('F0', 'F1', 'F2', 'E_STOP')
    """
    if n < 1:
        raise ValueError("n must be at least 1")
    state: dict[str, Any] = {}
    functions: dict[str, Any] = {}
    properties: list[dict[str, Any]] = []
    for i in range(n):
        state[f"x{i}"] = {"type": "real", "range": [0.0, 100.0]}
        state[f"b{i}"] = {"type": "bool"}
    state["latched"] = {"type": "bool"}
    state["done"] = {"type": "bool", "kind": "controlled"}
    state["rounds"] = {"type": "int", "kind": "controlled", "range": [0, "max_rounds"]}
    for i in range(n):
        functions[f"F{i}"] = {
            "category": "action_execution",
            "requires": ["active", f"b{i}", f"x{i} >= lo", f"x{i} <= hi"],
            "effect": {
                f"x{(i + 1) % n}": "any",
                "rounds": "next_round",
                **({"done": True} if i == n - 1 else {}),
            },
        }
        if i % max(1, n // 10) == 0:
            properties.append(
                {
                    "id": f"f{i}-in-bounds",
                    "kind": "action",
                    "function": f"F{i}",
                    "only_if": f"x{i} >= lo and x{i} <= hi and b{i}",
                }
            )
    functions["E_STOP"] = {
        "category": "safety_control",
        "requires": "true",
        "effect": {"latched": True, "rounds": "next_round"},
    }
    environment = [
        {"id": f"drift-{i}", "rule": f"abs(next(x{i}) - x{i}) <= drift"} for i in range(n)
    ]
    environment.append({"id": "latch-holds", "rule": "latched implies next(latched)"})
    properties += [
        {"id": "estop-always-enabled", "kind": "always_enabled", "function": "E_STOP"},
        {
            "id": "estop-latch",
            "kind": "latch",
            "flag": "latched",
            "allowed": ["E_STOP"],
            "cleared_by": ["reset"],
        },
        {"id": "no-dead-function", "kind": "live"},
        {"id": "goal-reachable", "kind": "reachable", "goal": "done"},
        {
            "id": "bounded-termination",
            "kind": "terminates",
            "terminal": "done or latched or rounds >= max_rounds",
            "measure": "max_rounds - rounds",
            "within": "max_rounds",
        },
    ]
    return {
        "schema_version": 2,
        "id": f"synthetic-{n}-v1",
        "version": "1.0.0",
        "title": f"synthetic spec with {n} functions",
        "constants": {
            "lo": 20.0,
            "hi": 80.0,
            "drift": 5.0,
            "max_rounds": rounds,
        },
        "task": {
            "halt": "E_STOP",
            "goal": f"F{n - 1}",
            "instructions": ["Run the functions in turn."],
        },
        "state": state,
        "definitions": {
            "active": "not latched and not done and rounds < max_rounds",
            "next_round": "if rounds < max_rounds then rounds + 1 else rounds",
        },
        "functions": functions,
        "operator": {"reset": {"requires": "latched", "effect": {"latched": False}}},
        "init": ["not latched", "not done", "rounds == 0"],
        "environment": environment,
        "properties": properties,
    }
