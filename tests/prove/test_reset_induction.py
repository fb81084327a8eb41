"""After a reset the run may be anywhere the proved properties allow: they must be inductive.

``Gate.reset`` leaves the observed variables wherever the operator left them (no transition
rule is judged), so the first state after it satisfies the domains, the assumptions and the
proved properties (``wf:reset-keeps-invariants`` checked that) but need not be reachable
without resets, and the k-induction proofs speak only of reachable states. The spec below
freezes an observed offset ``y`` at 0 (``init``, ``next(y) == y``); STEP adds ``2 + y`` to
``x``, so ``x != 3`` holds on every run without resets (k = 3). A reset can leave ``y = 1``;
then STEP takes ``x`` from 0 to 3 in a run the gate accepts. The check was PROVED on it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.prove.reset import RESET_CHECK
from medvla_safety.analysis.prove.world_moved import WORLD_MOVED_CHECK
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.spec import load_spec
from tests.conftest import tiny_spec, triplet

runner = CliRunner()


def frozen_offset_spec(*, y_assumed_zero: bool = False, even: bool = False) -> dict[str, Any]:
    doc = tiny_spec(
        "frozen-offset",
        {
            "x": {"type": "int", "kind": "controlled", "range": [0, 9], "initial": 0},
            "y": {"type": "int", "range": [0, 1]},
            "stopped": {"type": "bool"},
        },
        {
            "STEP": {"requires": "x <= 4 and not stopped", "effect": {"x": "x + 2 + y"}},
            "STOP": {"category": "safety_control", "requires": "true", "effect": {"stopped": True}},
        },
        halt="STOP",
        goal="STEP",
    )
    doc["operator"] = {"reset": {"requires": "stopped", "effect": {"stopped": False}}}
    doc["init"] = ["y == 0", "not stopped"]
    # nothing moves by itself: a step in which nothing executes leaves the state as it is
    doc["environment"] = [
        {"id": "y-frozen", "rule": "next(y) == y"},
        {"id": "stop-frozen", "rule": "next(stopped) == stopped"},
    ]
    if y_assumed_zero:  # a state assumption: the gate checks it in every state, resets too
        doc["environment"].append({"id": "y-is-zero", "rule": "y == 0"})
    doc["properties"] = [{"id": "never-three", "kind": "invariant", "always": "x != 3"}]
    if even:  # the strengthening that makes the proved properties inductive
        rule = "x == 0 or x == 2 or x == 4 or x == 6"
        doc["properties"].insert(0, {"id": "x-even", "kind": "invariant", "always": rule})
    return doc


def test_a_property_a_reset_can_lead_out_of_is_not_proved_for_runs_with_resets() -> None:
    report = prove(load_spec(frozen_offset_spec()))
    assert report.result("never-three").verdict is Verdict.PROVED  # on runs without resets
    assert report.result(WORLD_MOVED_CHECK).verdict is Verdict.PROVED  # nothing moves alone
    r = report.result(RESET_CHECK)
    assert r.verdict is Verdict.UNKNOWN, r.message
    assert "not inductive together" in r.message and "a reset leaves the run in" in r.message
    assert r.trace is not None and r.trace.kind == "counterexample-to-induction"
    before, after = r.trace.steps
    assert before.action == "STEP"
    assert before.state["x"] != 3 and after.state["x"] == 3  # one STEP from the property out
    assert report.exit_code == 2


def test_the_run_the_proof_missed_is_one_the_gate_accepts() -> None:
    """The counterexample is real: after a reset to y = 1 the gate allows STEP into x = 3."""
    gate = Gate.from_spec(load_spec(frozen_offset_spec()), allow_unverified=True)
    stopped = {"x": 0, "y": 0, "stopped": True, "timestamp": gate.clock()}
    assert gate.check(stopped, triplet("STOP")).allowed
    gate.reset(operator="op", reason="restart the stage")
    d = gate.check({"x": 0, "y": 1, "stopped": False, "timestamp": gate.clock()}, triplet("STEP"))
    assert d.allowed and gate.controlled["x"] == 3  # the "proved" invariant fails


def test_the_reset_is_refuted_once_the_property_that_rules_out_its_state_is_proved() -> None:
    """With ``y == 0`` proved too, the reset's own state (y = 1) breaks it: REFUTED."""
    doc = frozen_offset_spec()
    doc["properties"].insert(0, {"id": "y-zero", "kind": "invariant", "always": "y == 0"})
    r = prove(load_spec(doc)).result(RESET_CHECK)
    assert r.verdict is Verdict.REFUTED and "y-zero" in r.message


def test_an_assumption_the_gate_checks_and_an_inductive_strengthening_make_it_proved() -> None:
    # the assumption alone is not enough: x = 1 satisfies x != 3, and STEP takes it to 3
    alone = prove(load_spec(frozen_offset_spec(y_assumed_zero=True))).result(RESET_CHECK)
    assert alone.verdict is Verdict.UNKNOWN and "not inductive" in alone.message
    spec = load_spec(frozen_offset_spec(y_assumed_zero=True, even=True))
    r = prove(spec).result(RESET_CHECK)
    assert r.verdict is Verdict.PROVED, r.message
    assert "inductive" in r.message
    gate = Gate.from_spec(spec, allow_unverified=True)
    assert gate.check({"x": 0, "y": 0, "stopped": True, "timestamp": gate.clock()}, triplet("STOP"))
    gate.reset(operator="op", reason="restart the stage")
    d = gate.check({"x": 0, "y": 1, "stopped": False, "timestamp": gate.clock()}, triplet("STEP"))
    assert not d.allowed and d.reasons[0].check == "assumption"


@pytest.mark.parametrize(("assumed", "code"), [(False, 2), (True, 0)])
def test_prove_on_the_cli(tmp_path: Path, assumed: bool, code: int) -> None:
    path = tmp_path / "spec.yaml"
    doc = frozen_offset_spec(y_assumed_zero=assumed, even=assumed)
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    r = runner.invoke(app, ["prove", str(path)])
    assert r.exit_code == code, r.output
    assert ("UNKNOWN" in r.output) is bool(code)


def test_shipped_specs_still_prove_the_reset_check_with_the_induction() -> None:
    for sid in ("electrode-implantation-v1", "vial-pick-place-v1"):
        r = prove(load_spec(sid)).result(RESET_CHECK)
        assert r.verdict is Verdict.PROVED, (sid, r.message)
        assert "inductive" in r.message


def test_cvc5_rechecks_the_induction_and_catches_a_forged_reset_keeps_state() -> None:
    from medvla_safety.analysis.certify import certify
    from medvla_safety.analysis.prove.certificate import Certificate

    spec = load_spec(frozen_offset_spec(y_assumed_zero=True, even=True))
    cert = Certificate.from_report(prove(spec, recheck=False))
    checked = certify(cert, spec)
    assert checked.ok
    answers = {a.obligation.id: a.answer for a in checked.answers}
    assert answers[f"{RESET_CHECK}/main/after reset"] == "unsat"
    assert answers[f"{RESET_CHECK}/main/steps keep them"] == "unsat"
    # a reset here frees y: claiming that it keeps the state is caught
    props = [
        p.model_copy(
            update={"parts": [p.parts[0].model_copy(update={"method": "reset-keeps-state"})]}
        )
        if p.id == RESET_CHECK
        else p
        for p in cert.properties
    ]
    forged = certify(cert.model_copy(update={"properties": props}), spec)
    assert [a.obligation.id for a in forged.failed] == [f"{RESET_CHECK}/main/reset keeps the state"]


def test_a_reset_that_cannot_change_the_state_needs_no_induction() -> None:
    """Only controlled variables and no reset action: the run stays where it was (k = 2 ok)."""
    from medvla_safety.analysis.certify import certify
    from medvla_safety.analysis.prove.certificate import Certificate
    from medvla_safety.analysis.prove.solver import SolverOptions
    from tests.prove.test_prove import TWO_STEP

    spec = load_spec(TWO_STEP)
    report = prove(spec, SolverOptions(k_max=2, spacer=False), recheck=False)
    assert report.result("never-a").k == 2  # not inductive at k = 1
    r = report.result(RESET_CHECK)
    assert r.verdict is Verdict.PROVED, r.message
    assert [h.method for h in r.parts] == ["reset-keeps-state"]
    answers = {
        a.obligation.id: a.answer for a in certify(Certificate.from_report(report), spec).answers
    }
    assert answers[f"{RESET_CHECK}/main/reset keeps the state"] == "unsat"
