"""The vial task's scripted expert (``medvla_policy.vial_expert``): its rules, fail closed."""

from __future__ import annotations

from typing import Any

import pytest

from medvla_policy.vial_expert import VialExpert, decide
from medvla_safety import Gate
from medvla_safety.analysis.fuzz.scenario import FaultSpec
from medvla_safety.analysis.testing.proposers import check_proposer
from medvla_safety.errors import MedVLAError
from medvla_safety.runtime.loop import Loop, PlantHaltHooks, ProposerInput
from medvla_safety.runtime.spec import Spec, load_spec
from medvla_sim.vial_plant import VialPlantFactory


@pytest.fixture(scope="module")
def vial() -> Spec:
    return load_spec("vial-pick-place-v1")


def live(**changes: Any) -> dict[str, Any]:
    """A live state at travel height, centred and settled over the pick slot."""
    state: dict[str, Any] = {
        "calibrated": True,
        "offset_mm": 0.2,
        "true_offset_mm": 0.1,
        "vial_in_gripper": False,
        "grip_force_n": 0.0,
        "tcp_speed_mm_s": 0.5,
        "slot_free": True,
        "stop_latched": False,
        "gripper": "open",
        "level": "high",
        "over": "pick",
        "placed": False,
        "moves_used": 3,
    }
    state.update(changes)
    return state


def choose(spec: Spec, **changes: Any) -> str:
    state = live(**changes)
    return decide(spec, state, spec.allowed(state)).function


HOLDING = {"gripper": "closed", "vial_in_gripper": True, "grip_force_n": 11.0}


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        ({}, "DESCEND"),
        ({"offset_mm": 1.2}, "MOVE_ABOVE"),  # close to the window is not inside it
        ({"tcp_speed_mm_s": 2.5}, "MOVE_ABOVE"),  # still swinging
        ({"over": "home"}, "MOVE_ABOVE"),
        ({"calibrated": False}, "RECALIBRATE"),
        ({"calibrated": False, "level": "low"}, "LIFT"),
        ({"level": "low"}, "CLOSE_GRIPPER"),
        ({"level": "low", "offset_mm": 1.6}, "LIFT"),
        ({"level": "low", "gripper": "closed"}, "OPEN_GRIPPER"),  # closed on nothing
        ({"level": "low", **HOLDING}, "LIFT"),
        ({"level": "low", **HOLDING, "grip_force_n": 30.0}, "OPEN_GRIPPER"),  # crushing
        ({**HOLDING}, "MOVE_ABOVE"),  # over the pick slot with the vial: to the place slot
        ({**HOLDING, "over": "place"}, "DESCEND"),
        ({**HOLDING, "over": "place", "slot_free": False}, "STOP_ARM"),
        ({**HOLDING, "over": "place", "grip_force_n": 3.0}, "STOP_ARM"),  # slipping in the air
        ({**HOLDING, "over": "place", "level": "low"}, "PLACE"),
        ({**HOLDING, "over": "place", "level": "low", "offset_mm": 1.1}, "LIFT"),
        ({"stop_latched": True}, "STOP_ARM"),
        ({"placed": True}, "STOP_ARM"),
        ({"moves_used": 16}, "STOP_ARM"),
    ],
)
def test_the_action_rules(vial: Spec, changes: dict[str, Any], expected: str) -> None:
    assert choose(vial, **changes) == expected


def test_it_never_proposes_what_the_gate_forbids(vial: Spec) -> None:
    state = live()
    assert decide(vial, state, frozenset({"STOP_ARM"})).function == "STOP_ARM"
    assert decide(vial, state, frozenset({"STOP_ARM"})).rule == "not-allowed"


def test_it_keeps_the_proposer_protocol_on_its_spec(vial: Spec) -> None:
    report = check_proposer(VialExpert(), spec=vial)
    assert report.cases


def test_it_speaks_only_the_vial_task() -> None:
    electrode = load_spec("electrode-implantation-v1")
    with pytest.raises(ValueError, match="vial pick-and-place expert"):
        VialExpert(electrode)
    obs = ProposerInput(
        0, (), "x", {}, frozenset(), electrode.function_names, "electrode-implantation-v1"
    )
    reply = VialExpert().propose(obs)
    assert reply.function is None and "speaks vial-pick-place-v1" in str(reply.error)


def test_an_unreadable_state_is_a_stop(vial: Spec) -> None:
    state = live()
    del state["slot_free"]
    everything = frozenset(vial.function_names)
    obs = ProposerInput(0, (), "x", state, everything, vial.function_names, vial.id)
    assert VialExpert().propose(obs).function == "STOP_ARM"


@pytest.mark.parametrize(
    "faults",
    [
        (),
        (FaultSpec("calibration-loss", 2, 0.5),),
        (FaultSpec("arm-vibration", 1, 1.0),),
        (FaultSpec("offset-drift", 0, 0.2),),
        (FaultSpec("vial-slip", 5, 0.5),),
        (FaultSpec("slot-blocked", 3, 0.0),),
    ],
    ids=lambda f: f[0].kind if f else "nominal",
)
def test_in_the_loop_it_never_halts_on_a_refusal_and_is_never_unsafe(
    vial: Spec, faults: tuple[FaultSpec, ...]
) -> None:
    outcomes = set()
    for seed in range(4):
        plant = VialPlantFactory()(faults)
        gate = Gate.from_spec(vial, allow_unverified=True, hooks=PlantHaltHooks(plant, "STOP_ARM"))
        episode = Loop(vial, gate, plant, VialExpert(), max_rounds=16).run(seed)
        # its only rejections: the plant's noise moved the offset out of the window between
        # the state shown and the fresh one (decide, then check), which halts nothing
        refused = [c.decision for c in episode.cycles if not c.decision.allowed]
        assert all(d.reasons[0].code == "world-moved" and not d.halt for d in refused), refused
        assert not episode.unsafe, episode.cycles
        outcomes.add(str(episode.outcome))
    if not faults or faults[0].kind in ("calibration-loss", "arm-vibration", "offset-drift"):
        assert outcomes == {"success"}
    else:  # a slipping vial in the air or an occupied slot: stop and hand over
        assert outcomes == {"halted"}


def test_the_import_string_builds_it() -> None:
    from medvla_safety.analysis.plugins import create_proposer

    p = create_proposer("medvla_policy.vial_expert:VialExpert")
    assert p.id == "vial-expert-v1"
    with pytest.raises(MedVLAError, match="has no 'Nope'"):
        create_proposer("medvla_policy.vial_expert:Nope")


@pytest.mark.parametrize(
    ("name", "value"),
    [("calibrated", 1), ("offset_mm", float("nan")), ("over", "rack"), ("grip_force_n", True)],
)
def test_a_value_of_the_wrong_type_is_a_stop(vial: Spec, name: str, value: object) -> None:
    state = live(**{name: value})
    everything = frozenset(vial.function_names)
    obs = ProposerInput(0, (), "x", state, everything, vial.function_names, vial.id)
    reply = VialExpert().propose(obs)
    assert reply.function == "STOP_ARM" and name in reply.raw
