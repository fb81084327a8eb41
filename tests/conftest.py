"""Shared fixtures: the shipped spec, its document, and ready-made states."""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, settings

from medvla_safety.spec import Spec, load_spec

ROOT = Path(__file__).resolve().parent.parent
SPEC_PATH = ROOT / "specs" / "electrode_implantation.yaml"

settings.register_profile(
    "ci", deadline=None, suppress_health_check=[HealthCheck.too_slow], print_blob=True
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def spec() -> Spec:
    return load_spec(SPEC_PATH)


@pytest.fixture(scope="session")
def _spec_doc_original() -> dict[str, Any]:
    return yaml.safe_load(SPEC_PATH.read_text())


@pytest.fixture
def spec_doc(_spec_doc_original: dict[str, Any]) -> dict[str, Any]:
    """The shipped spec's document: a fresh copy per test, so tests may change it."""
    return copy.deepcopy(_spec_doc_original)


@pytest.fixture
def mutate(spec_doc: dict[str, Any]) -> Callable[[Callable[[dict[str, Any]], None]], Spec]:
    """Load a copy of the shipped spec changed by ``fn``."""

    def run(fn: Callable[[dict[str, Any]], None]) -> Spec:
        doc = copy.deepcopy(spec_doc)
        fn(doc)
        return load_spec(doc)

    return run


def ready_state(**changes: Any) -> dict[str, Any]:
    """A valid state in which every function is enabled (aligned, vision ready)."""
    state: dict[str, Any] = {
        "camera_ok": True,
        "exposure": 0.5,
        "focus": 0.8,
        "range_initialized": True,
        "err_x_um": 1.0,
        "err_y_um": -2.0,
        "estop_latched": False,
        "phase": "preparing",  # the controlled variables at their initial values: a gate's
        "inserted": False,  # first state (pass ``**gate.controlled`` for later ones)
        "rounds_used": 0,
        "timestamp": time.time(),
    }
    state.update(changes)
    return state


def triplet(function: str, think: str = "reasoning", answer: str = "judgement") -> str:
    return f"<think>{think}</think><answer>{answer}</answer><function>{function}</function>"


def tiny_spec(
    sid: str, state: dict[str, Any], functions: dict[str, Any], *, halt: str, goal: str
) -> dict[str, Any]:
    """A minimal schema-2 spec document (``sid-v1``) for tests of one behaviour."""
    return {
        "id": f"{sid}-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": halt, "goal": goal, "instructions": ["Go."]},
        "state": state,
        "functions": {
            name: {"category": "action_execution", **body} for name, body in functions.items()
        },
    }


#: Per-test timeouts (pytest-timeout): every test has pyproject.toml's ``timeout`` (300 s);
#: one marked slow (training, whole pipelines, hypothesis searches over the simulator) has this.
SLOW_TIMEOUT_S = 900


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("slow") and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT_S))
