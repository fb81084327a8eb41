"""The simulator as the fuzzer's plant: faults, rendered states, replayed counterexamples."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from medvla_safety.analysis.fuzz import replay
from medvla_safety.analysis.fuzz.cases import trace_case, write_case
from medvla_safety.analysis.fuzz.scenario import FaultSpec
from medvla_safety.analysis.prove import prove
from medvla_safety.errors import MedVLAError
from medvla_safety.runtime.spec import load_spec
from medvla_sim.faults import FaultKind
from medvla_sim.fuzzing import SimPlantFactory


def test_every_fault_kind_maps_to_a_sim_fault() -> None:
    factory = SimPlantFactory(width=64, height=64)
    kinds = {
        factory.fault(FaultSpec(k, 1, 0.5)).kind
        for k in load_spec("electrode-implantation-v1").task.faults
    }
    assert FaultKind.CAMERA_FAILURE in kinds and FaultKind.ESTOP_PRESS in kinds
    assert len(kinds) == len(load_spec("electrode-implantation-v1").task.faults)
    with pytest.raises(MedVLAError, match="no fault"):
        factory.fault(FaultSpec("meteor-strike", 0))
    with pytest.raises(MedVLAError, match="unknown sim plant option"):
        SimPlantFactory(widht=64)


def test_a_camera_failure_fault_is_seen_by_the_plant() -> None:
    factory = SimPlantFactory(width=128, height=128)
    plant = factory((FaultSpec("camera-failure", 1, 0.0),))
    try:
        assert plant.reset(seed=3).measured["camera_ok"] is True
        plant.execute("ADJUST_FOCUS")
        assert plant.observe().measured["camera_ok"] is False
    finally:
        plant.close()


def test_rendered_states_match_what_they_say() -> None:
    render = SimPlantFactory().renderer()
    base = {
        "camera_ok": True,
        "exposure": 0.5,
        "focus": 0.9,
        "range_initialized": True,
        "err_x_um": 40.0,
        "err_y_um": -25.0,
        "estop_latched": False,
        "phase": "aligning",
        "inserted": False,
        "rounds_used": 1,
    }
    a, b = render(base)
    assert a.shape == b.shape and a.dtype == np.uint8
    dark = render({**base, "camera_ok": False})
    assert dark[0].mean() < 0.25 * a.mean()
    bright = render({**base, "exposure": 0.62})
    assert bright[0].mean() > a.mean()


def test_a_refuted_proof_replays_in_the_simulator(mutate: Any, tmp_path: Path) -> None:
    broken = mutate(
        lambda d: d["functions"]["INSERT"].update(
            requires=["active", "vision_ready", "range_initialized"]
        )
    )
    result = prove(broken).result("insert-only-when-truly-aligned")
    case = write_case(trace_case(broken, result, plant="sim"), tmp_path, "trace")
    replayed = replay(case)
    assert replayed.reproduced, replayed.got
    last = replayed.got["steps"][-1]
    assert last["action"] == "INSERT" and last["allowed"] is True
    assert last["ok"] is False  # the needle missed the hole in MuJoCo
