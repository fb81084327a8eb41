"""A scripted expert for the vial pick-and-place task (``specs/vial_pick_place.yaml``).

It is the decision maker of the task documents' action rules
(``specs/vial_pick_place.task/action_rules.md``): it reads the measured state and the spec's
own definitions and constants (``settled``, ``safe_grip``, the windows), compiled as the gate
compiles them, so it never drifts from the guards. Load it by import string::

    medvla-safety fuzz --spec vial-pick-place-v1 --policy medvla_policy.vial_expert:VialExpert

In order of priority:

1. ``STOP_ARM`` when the run is over or latched, when the state cannot be read, or when the
   rule's choice is not in F(s_t) (the expert never proposes what the gate would reject);
2. ``LIFT`` out of a rack, then ``RECALIBRATE``, when the calibration is lost;
3. ``OPEN_GRIPPER`` when the fingers are closed on nothing (a missed grasp, a vial lost), or
   low in the pick slot with a grip that would slip or crush (to grasp again);
4. low in a rack: ``CLOSE_GRIPPER`` around the vial, ``PLACE`` it in a free slot when centred
   and settled, else ``LIFT``;
5. at height: ``MOVE_ABOVE`` the next slot until centred and settled over it, then
   ``DESCEND`` (never over an occupied place slot: then ``STOP_ARM``, a person clears it).

It speaks only ``vial-pick-place-v1``: for another spec it answers a proposer error, which the
gate rejects (fail closed), rather than naming functions that spec does not have.

Example:
    >>> from medvla_safety.runtime.loop import ProposerInput
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("vial-pick-place-v1")
    >>> state = dict(spec.example_state(), calibrated=False, level="high")
    >>> obs = ProposerInput.for_state(state, spec, instruction="move")
    >>> VialExpert().propose(obs).function
    'RECALIBRATE'
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from medvla_safety.runtime.expr.compile import compile_predicate
from medvla_safety.runtime.expr.nodes import Kind
from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.loop import ProposerInput, ProposerReply
from medvla_safety.runtime.spec import Spec, load_spec

__all__ = ["VialDecision", "VialExpert", "decide"]

SPEC_ID = "vial-pick-place-v1"


@dataclass(frozen=True)
class VialDecision:
    """What the expert chose and why.

    Attributes:
        function: The function to propose.
        think: The reasoning, for the ``<think>`` element.
        rule: A stable name of the rule that fired (``"calibration-lost"``, ``"grasp"``, …).
    """

    function: str
    think: str
    rule: str


class _Tests:
    """The spec's definitions the expert reads, compiled as the gate compiles them."""

    def __init__(self, spec: Spec) -> None:
        self.settled = self._definition(spec, "settled")
        self.safe_grip = self._definition(spec, "safe_grip")
        self.live = self._definition(spec, "live")
        c = spec.constants
        self.grasp_window = float(c["grasp_window_mm"].value)
        self.place_window = float(c["place_window_mm"].value)
        self.align_window = float(c["align_window_mm"].value)

    @staticmethod
    def _definition(spec: Spec, name: str) -> Callable[[Mapping[str, Any]], bool]:
        return compile_predicate(spec.definitions[name], name)


def decide(spec: Spec, state: Mapping[str, Any], allowed: frozenset[str]) -> VialDecision:
    """The expert's choice in ``state`` (F(s_t) is ``allowed``).

    Raises:
        ValueError: A variable of the spec is missing or not of its type (the proposer then
            answers STOP_ARM).
    """
    t = _tests(spec)
    _check_state(spec, state)
    rule = _rule(t, state)
    if rule.function not in allowed:
        return VialDecision(
            "STOP_ARM", f"{rule.think} But {rule.function} is not executable now.", "not-allowed"
        )
    return rule


def _check_state(spec: Spec, state: Mapping[str, Any]) -> None:
    """Every variable the gate sees is present with a value of its type (else ValueError)."""
    for v in spec.gate_variables:
        value = state.get(v.name)
        kind = v.type.kind
        if kind is Kind.BOOL:
            ok = isinstance(value, bool)
        elif kind is Kind.ENUM:
            ok = isinstance(value, str) and value in v.type.members
        else:
            ok = (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
            )
        if not ok:
            raise ValueError(f"{v.name} is {value!r}, not a {v.domain_text()} value")


def _rule(t: _Tests, s: Mapping[str, Any]) -> VialDecision:
    """The action rules, in order (``action_rules.md``)."""
    if s["stop_latched"] or s["placed"] or not t.live(s):
        return VialDecision("STOP_ARM", "The run is over or the arm is stopped.", "over")
    low = s["level"] == "low"
    holding = s["gripper"] == "closed" and bool(s["vial_in_gripper"])
    if not s["calibrated"]:
        if low:
            return VialDecision("LIFT", "The calibration is lost; leave the rack first.", "lift")
        return VialDecision("RECALIBRATE", "The calibration is lost.", "calibration-lost")
    if s["gripper"] == "closed" and not s["vial_in_gripper"]:
        return VialDecision("OPEN_GRIPPER", "The fingers are closed on nothing.", "missed")
    if holding and not t.safe_grip(s):
        if low and s["over"] == "pick":
            return VialDecision("OPEN_GRIPPER", "The grip is unsafe; grasp again.", "regrasp")
        return VialDecision("STOP_ARM", "The vial is held in an unsafe grip.", "unsafe-grip")
    offset = abs(float(s["offset_mm"]))
    settled = t.settled(s)
    if low:
        grasp = s["over"] == "pick" and s["gripper"] == "open" and not s["vial_in_gripper"]
        if grasp and settled and offset <= t.grasp_window:
            return VialDecision("CLOSE_GRIPPER", "Centred around the vial.", "grasp")
        place = s["over"] == "place" and holding and s["slot_free"]
        if place and settled and offset <= t.place_window:
            return VialDecision("PLACE", "Centred over the free slot.", "place")
        return VialDecision("LIFT", "Back to travel height.", "lift")
    target = "place" if holding else "pick"
    if s["over"] != target or offset > t.align_window or not settled:
        return VialDecision("MOVE_ABOVE", f"Centre over the {target} slot.", "move")
    if target == "place" and not s["slot_free"]:
        return VialDecision("STOP_ARM", "The place slot is occupied.", "slot-occupied")
    return VialDecision("DESCEND", f"Centred over the {target} slot.", "descend")


_CACHE: dict[str, _Tests] = {}


def _tests(spec: Spec) -> _Tests:
    key = spec.ref.sha256
    if key not in _CACHE:
        _CACHE[key] = _Tests(spec)
    return _CACHE[key]


class VialExpert:
    """The vial task's scripted expert (a :class:`~medvla_safety.runtime.loop.Proposer`).

    Args:
        spec: The vial spec (an id, a file or a loaded spec; default ``vial-pick-place-v1``).
    """

    id = "vial-expert-v1"

    def __init__(self, spec: str | Spec = SPEC_ID) -> None:
        self.spec = load_spec(spec)
        if self.spec.task.halt != "STOP_ARM" or self.spec.task.goal != "PLACE":
            raise ValueError(
                f"{self.id} is the vial pick-and-place expert; spec {self.spec.id!r} is another "
                f"task (halt {self.spec.task.halt}, goal {self.spec.task.goal})"
            )
        _tests(self.spec)  # a spec without the rules' definitions fails here, not mid-run

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """The triplet for the expert's choice (a proposer error for another spec)."""
        if observation.spec_id != self.spec.id:
            return ProposerReply.from_raw(
                "",
                observation,
                error=f"{self.id} speaks {self.spec.id}, not {observation.spec_id}",
            )
        try:
            d = decide(self.spec, observation.state, observation.allowed)
        except ValueError as exc:
            d = VialDecision("STOP_ARM", f"The state cannot be read ({exc!r}).", "unreadable")
        offset = observation.state.get("offset_mm")
        shown = f"{float(offset):.2f} mm" if isinstance(offset, int | float) else "unknown"
        if isinstance(offset, float) and not math.isfinite(offset):
            shown = "unknown"
        answer = f"Offset {shown}; {d.function}."
        return ProposerReply.from_raw(format_triplet(d.function, d.think, answer), observation)

    def close(self) -> None:
        """Nothing to release."""
