"""The oracle decides the re-ask and reset checks on runs with those steps, and replays them.

``wf:world-moved-keeps-invariants`` and ``wf:reset-keeps-invariants`` claim the proved safety
properties survive steps the model alone does not take: a rejection that executes nothing,
and ``Gate.reset``. Before, the oracle answered neither, so a false PROVED there could only be
found by someone looking; here it explores the runs with those steps and judges the
properties on them, and ``compare`` reports a false PROVED as a disagreement.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from medvla_safety.analysis.oracle import (
    EXTENDED_CHECKS,
    Confirmation,
    Outcome,
    check_spec,
    confirm_trace,
)
from medvla_safety.analysis.oracle.extended import REASK
from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.testing.differential import compare
from medvla_safety.runtime.spec import load_spec
from tests.conftest import tiny_spec
from tests.prove.test_reset_induction import frozen_offset_spec
from tests.prove.test_world_moved import vent_spec

REASK_CHECK, RESET_CHECK = EXTENDED_CHECKS


def bleed_spec() -> dict[str, Any]:
    """A pressure every function sets to 0 and that creeps up by 1 per cycle on its own.

    The step relation ``next(p) <= 1`` holds across every step of the model, not across a
    re-ask; no state property is at stake, so a reset (any state after it) keeps it.
    """
    doc = tiny_spec(
        "bleed",
        {
            "p": {"type": "int", "range": [0, 3]},
            "on": {"type": "bool", "kind": "controlled", "initial": False},
        },
        {
            "VENT": {"requires": "true", "effect": {"p": 0, "on": True}},
            "HALT": {"category": "safety_control", "requires": "true", "effect": {"p": 0}},
        },
        halt="HALT",
        goal="VENT",
    )
    doc["init"] = ["p == 0"]
    doc["environment"] = [{"id": "creeps", "rule": "next(p) <= p + 1"}]
    doc["properties"] = [{"id": "low-after", "kind": "step", "relation": "next(p) <= 1"}]
    return doc


def labels(path: Any) -> list[str | None]:
    return [step.action for step in path]


def test_a_re_ask_that_breaks_an_invariant_is_a_path_through_it() -> None:
    r = check_spec(load_spec(vent_spec())).result(REASK_CHECK)
    assert r.outcome is Outcome.VIOLATED and r.authoritative, r.to_text()
    assert "'vented-means-low' (invariant) fails" in r.reason
    assert labels(r.path) == ["VENT", REASK, None]
    last = r.path[-1].state
    assert last["vented"] is True and last["pressure"] == 2
    # a relief valve keeps the pressure while vented: the re-ask keeps the invariant
    held = check_spec(load_spec(vent_spec(relief_valve=True))).result(REASK_CHECK)
    assert held.outcome is Outcome.HOLDS, held.to_text()
    # the reset (VENT's flag cleared) keeps it in both
    assert check_spec(load_spec(vent_spec())).result(RESET_CHECK).outcome is Outcome.HOLDS


def test_a_reset_that_leaves_the_run_outside_the_proof_is_a_path_through_it() -> None:
    r = check_spec(load_spec(frozen_offset_spec())).result(RESET_CHECK)
    assert r.outcome is Outcome.VIOLATED, r.to_text()
    assert labels(r.path) == ["reset (operator:reset)", "STEP", None]
    after_reset, last = r.path[1].state, r.path[2].state
    assert after_reset["y"] == 1 and last["x"] == 3  # y left at 1 by the operator, then STEP
    # an assumption the gate checks in every state (y == 0) rules that state out
    held = check_spec(load_spec(frozen_offset_spec(y_assumed_zero=True))).result(RESET_CHECK)
    assert held.outcome is Outcome.HOLDS, held.to_text()
    # nothing moves alone there: a re-ask keeps the state as it is
    assert check_spec(load_spec(frozen_offset_spec())).result(REASK_CHECK).outcome is (
        Outcome.HOLDS
    )


def test_a_step_relation_is_judged_across_a_re_ask_and_not_across_a_reset() -> None:
    report = check_spec(load_spec(bleed_spec()))
    assert report.result("low-after").outcome is Outcome.HOLDS  # on the model's own steps
    r = report.result(REASK_CHECK)
    assert r.outcome is Outcome.VIOLATED, r.to_text()
    assert f"the step {REASK} breaks 'low-after' (step)" in r.reason
    assert [s.state["p"] for s in r.path] == [0, 1, 2]
    assert report.result(RESET_CHECK).outcome is Outcome.HOLDS


def test_the_checks_judge_only_the_properties_kept() -> None:
    spec = load_spec(vent_spec())
    r = check_spec(spec, kept=set()).result(REASK_CHECK)
    assert r.outcome is Outcome.HOLDS and "0 kept properties hold" in r.reason
    kept = check_spec(spec, kept={"vented-means-low"}).result(REASK_CHECK)
    assert kept.outcome is Outcome.VIOLATED


def test_a_space_too_large_is_unsupported_for_both_checks() -> None:
    report = check_spec(load_spec("electrode-implantation-v1"))
    for check in EXTENDED_CHECKS:
        assert report.result(check).outcome is Outcome.UNSUPPORTED


def test_the_provers_re_ask_and_reset_counterexamples_are_confirmed() -> None:
    frozen = frozen_offset_spec()  # y starts at 0 and never moves, but a reset may leave it 1
    frozen["properties"] = [{"id": "y-zero", "kind": "invariant", "always": "y == 0"}]
    for doc, check in (
        (vent_spec(), REASK_CHECK),
        (bleed_spec(), REASK_CHECK),
        (frozen, RESET_CHECK),
    ):
        spec = load_spec(doc)
        r = prove(spec).result(check)
        assert r.verdict is Verdict.REFUTED and r.trace is not None, r.message
        steps = [(s.state, s.action) for s in r.trace.steps]
        got, why = confirm_trace(spec, check, steps, from_init=r.trace.from_init)
        assert got is Confirmation.CONFIRMED, why


def test_a_re_ask_counterexample_that_is_no_such_step_or_breaks_nothing_is_invalid() -> None:
    spec = load_spec(vent_spec())
    s0 = {"vented": True, "pressure": 1, "stopped": False}
    jump = [(s0, REASK), ({**s0, "pressure": 3}, None)]  # the pressure creeps by 1, not 2
    got, why = confirm_trace(spec, REASK_CHECK, jump, from_init=False)
    assert got is Confirmation.INVALID and "does not follow state 0 by a re-ask" in why
    moved = [(s0, REASK), ({**s0, "vented": False}, None)]  # a controlled value changed
    assert confirm_trace(spec, REASK_CHECK, moved, from_init=False)[0] is Confirmation.INVALID
    calm = [({**s0, "pressure": 0}, REASK), (s0, None)]  # 0 to 1: the invariant still holds
    got, why = confirm_trace(spec, REASK_CHECK, calm, from_init=False)
    assert got is Confirmation.INVALID and "no safety property" in why
    reset = load_spec(frozen_offset_spec())
    # x is the gate's and the reset does not touch it: 0 cannot become 2
    bad = [
        ({"x": 0, "y": 0, "stopped": True}, "operator:reset"),
        ({"x": 2, "y": 1, "stopped": False}, None),
    ]
    assert confirm_trace(reset, RESET_CHECK, bad, from_init=False)[0] is Confirmation.INVALID


@pytest.mark.parametrize(
    ("doc", "check"),
    [(vent_spec(), REASK_CHECK), (bleed_spec(), REASK_CHECK), (frozen_offset_spec(), RESET_CHECK)],
    ids=["re-ask-breaks-an-invariant", "re-ask-breaks-a-relation", "reset-leaves-the-proof"],
)
def test_a_false_proved_re_ask_or_reset_check_is_a_disagreement(
    monkeypatch: pytest.MonkeyPatch, doc: dict[str, Any], check: str
) -> None:
    """A prover that says PROVED where the honest one does not is caught by ``compare``."""
    import medvla_safety.analysis.prove as prove_pkg

    spec = load_spec(doc)
    honest = compare(spec, certify_proofs=False)
    assert honest.disagreements == () and honest.verdicts[check] != "PROVED"
    real = prove_pkg.prove

    def proves_it(spec: Any, *args: Any, **kwargs: Any) -> Any:
        report = real(spec, *args, **kwargs)
        edit = {"verdict": Verdict.PROVED, "trace": None, "message": "doctored"}
        results = tuple(replace(r, **edit) if r.id == check else r for r in report.results)
        return replace(report, results=results)

    monkeypatch.setattr(prove_pkg, "prove", proves_it)
    found = compare(spec, certify_proofs=False).disagreements
    assert [(d.kind, d.property_id) for d in found] == [("false-proved", check)]
    assert found[0].path and found[0].path[-1].action is None
