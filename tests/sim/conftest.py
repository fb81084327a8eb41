"""Shared fixtures for the simulator tests.

Building a plant creates an OpenGL context and calibrates the focus (~0.3 s), so tests share a
few plants per module and reset them per test; every test passes its own seed.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

import medvla_sim as sim
from tests.sim.simtest_support import Expert, load_spec_yaml


@pytest.fixture(scope="session")
def spec_yaml() -> dict[str, Any]:
    data: dict[str, Any] = load_spec_yaml()
    return data


@pytest.fixture(scope="session")
def expert(spec_yaml: dict[str, Any]) -> Expert:
    return Expert(spec_yaml)


@pytest.fixture(scope="module")
def plant() -> Iterator[sim.ImplantationPlant]:
    """A default (256 x 256) plant shared by a module's tests."""
    p = sim.ImplantationPlant()
    yield p
    p.close()


@pytest.fixture(scope="module")
def small_plant() -> Iterator[sim.ImplantationPlant]:
    """A fast 128 x 128 plant for tests that do not measure precision."""
    p = sim.ImplantationPlant(sim.EpisodeConfig(width=128, height=128))
    yield p
    p.close()
