"""A reset applies the operator action the spec declares for it (task.reset), by declaration.

Issue 21 item 5: ``Gate.reset`` applied only an action literally named ``reset``; a latch
cleared by ``clear_stop`` proved fine, the reset ignored it, and the gate then accepted a state
that breaks a proved invariant. Now the spec declares the action, a latch cleared by another one
is a spec error, and ``prove`` checks the state after a reset (``wf:reset-keeps-invariants``).
"""

from __future__ import annotations

import copy
import re
from typing import Any

import pytest

from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.prove.reset import RESET_CHECK
from medvla_safety.errors import SpecError
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.spec import Spec, load_spec
from tests.conftest import tiny_spec, triplet

NOW = 1000.0
INVARIANT = "stage == 'halted' implies stop_latched"


def stop_spec(*, declare: bool = True, latch: bool = True, clears_stage: bool = True) -> Any:
    """A stage that homes, a stop latch cleared by the operator action ``clear_stop``."""
    doc = tiny_spec(
        "stop-latch",
        {
            "stop_latched": {"type": "bool"},
            "stage": {
                "type": "enum",
                "kind": "controlled",
                "values": ["idle", "homed", "halted"],
                "initial": "idle",
            },
        },
        {
            "HOME": {
                "requires": "not stop_latched and stage != 'halted'",
                "effect": {"stage": "'homed'"},
            },
            "STOP": {
                "category": "safety_control",
                "requires": "true",
                "effect": {"stop_latched": True, "stage": "'halted'"},
            },
        },
        halt="STOP",
        goal="HOME",
    )
    effect: dict[str, Any] = {"stop_latched": False}
    if clears_stage:
        effect["stage"] = "'idle'"
    doc["operator"] = {"clear_stop": {"requires": "stop_latched", "effect": effect}}
    doc["environment"] = [{"id": "latch-holds", "rule": "stop_latched implies next(stop_latched)"}]
    doc["properties"] = [{"id": "halted-is-latched", "kind": "invariant", "always": INVARIANT}]
    if latch:
        doc["properties"].append(
            {
                "id": "stop-latch",
                "kind": "latch",
                "flag": "stop_latched",
                "allowed": ["STOP"],
                "cleared_by": ["clear_stop"],
            }
        )
    if declare:
        doc["task"]["reset"] = "clear_stop"
    return doc


def gate_for(doc: Any) -> Gate:
    return Gate.from_spec(load_spec(doc), allow_unverified=True, clock=lambda: NOW)


# ---- load_spec -----------------------------------------------------------------------------


def test_the_shipped_spec_resets_with_its_reset_action(spec: Spec) -> None:
    assert spec.task.reset == "reset"


def test_a_latch_cleared_by_an_action_the_gate_never_applies_is_a_spec_error() -> None:
    with pytest.raises(SpecError) as err:
        load_spec(stop_spec(declare=False))
    text = str(err.value)
    assert "latch 'stop-latch' is cleared by operator action 'clear_stop'" in text
    assert "the gate never applies" in text
    assert "task: {reset: clear_stop}" in text


def test_a_latch_cleared_by_another_than_the_declared_reset_is_a_spec_error() -> None:
    doc = stop_spec()
    doc["operator"]["reset"] = {"requires": "true"}
    doc["task"]["reset"] = "reset"
    with pytest.raises(SpecError, match=re.escape("Gate.reset applies operator action 'reset'")):
        load_spec(doc)


def test_an_unknown_reset_action_is_a_spec_error() -> None:
    doc = stop_spec()
    doc["task"]["reset"] = "clear_stp"
    with pytest.raises(
        SpecError, match=re.escape("task.reset names unknown operator action 'clear_stp'")
    ):
        load_spec(doc)


def test_a_declared_reset_action_loads() -> None:
    assert load_spec(stop_spec()).task.reset == "clear_stop"


def test_without_a_declaration_the_action_named_reset_is_the_reset(spec_doc: Any) -> None:
    # other specs keep loading, with the same hash: task.reset absent means 'reset'
    doc = copy.deepcopy(spec_doc)
    assert "reset" not in doc["task"]
    plain = load_spec(doc)
    doc["task"]["reset"] = "reset"
    declared = load_spec(doc)
    assert plain.task.reset == declared.task.reset == "reset"
    assert plain.sha256 != declared.sha256  # a declaration is part of the document


# ---- Gate.reset / Gate.check ---------------------------------------------------------------


def test_reset_applies_the_declared_action_and_the_gate_keeps_the_invariant() -> None:
    gate = gate_for(stop_spec())
    assert gate.check(
        {"stop_latched": False, "stage": "idle", "timestamp": NOW}, triplet("STOP")
    ).allowed
    assert gate.controlled == {"stage": "halted"}
    gate.reset(operator="op", reason="handover done")
    assert gate.controlled == {"stage": "idle"}  # clear_stop's effect
    # the state the old gate accepted (stage still 'halted', latch cleared) is rejected now
    bad = gate.check({"stop_latched": False, "stage": "halted", "timestamp": NOW}, triplet("HOME"))
    assert not bad.allowed
    assert bad.reasons[0].code == "controlled-mismatch"


def test_after_the_reset_the_run_goes_on_from_the_actions_effects() -> None:
    gate = gate_for(stop_spec())
    gate.check({"stop_latched": False, "stage": "idle", "timestamp": NOW}, triplet("STOP"))
    gate.reset(operator="op", reason="handover done")
    d = gate.check({"stop_latched": False, "stage": "idle", "timestamp": NOW}, triplet("HOME"))
    assert d.allowed, d.reasons
    assert gate.controlled == {"stage": "homed"}


# ---- prove ---------------------------------------------------------------------------------


def test_prove_checks_the_state_after_the_reset() -> None:
    r = prove(load_spec(stop_spec())).result(RESET_CHECK)
    assert r.verdict is Verdict.PROVED, r.message
    assert "operator:clear_stop" in r.message


def test_a_reset_that_applies_nothing_is_refuted_with_a_counterexample() -> None:
    # no latch names clear_stop, no task.reset: Gate.reset applies no action, so the stage
    # stays 'halted' while the operator clears the latch
    report = prove(load_spec(stop_spec(declare=False, latch=False)))
    r = report.result(RESET_CHECK)
    assert r.verdict is Verdict.REFUTED, r.message
    assert report.exit_code == 1
    assert "halted-is-latched" in r.message
    assert r.trace is not None and len(r.trace.steps) == 2
    before, after = r.trace.steps
    assert before.action == "gate reset (no operator action)"
    assert after.state["stage"] == "halted" and after.state["stop_latched"] is False
    assert INVARIANT in "\n".join(r.trace.explanation)
    # the invariant itself is PROVED: only the reset takes the run outside it
    assert report.result("halted-is-latched").verdict is Verdict.PROVED


def test_a_reset_action_whose_effect_breaks_an_invariant_refutes_the_invariant() -> None:
    # the declared action is a step of the model, so its own effect is judged there
    report = prove(load_spec(stop_spec(clears_stage=False)))
    r = report.result("halted-is-latched")
    assert r.verdict is Verdict.REFUTED, r.message
    assert r.trace is not None and "operator:clear_stop" in r.trace.actions


def test_a_gate_refuses_to_start_on_a_spec_whose_reset_is_refuted() -> None:
    from medvla_safety.errors import CertificateError

    with pytest.raises(CertificateError, match=RESET_CHECK):
        Gate.from_spec(load_spec(stop_spec(declare=False, latch=False)), reprove=True)
