"""k-induction considers a violating step that leaves the state unchanged (a stutter).

The simple-path constraint of the induction step makes the states *before* the violating step
pairwise distinct, never the state after it: a shortest violating path never repeats a state
before its violation, but its last step may well lead back to a state it has seen (WAIT).
"""

from __future__ import annotations

from typing import Any

import pytest

from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.prove import SolverOptions, Verdict, prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.errors import CertificateError
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.spec import load_spec


def counters(**extra_props: Any) -> dict[str, Any]:
    """Three counters; STEP counts x up, WAIT (enabled once x >= 1) and HALT change nothing.

    WAIT is not enabled in the initial state, so no path of length 0 shows a stutter: only
    an induction step that admits one finds the violation at k = 0.
    """
    counter = {"type": "int", "kind": "controlled", "range": [0, 3], "initial": 0}
    return {
        "id": "stutter-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": "HALT", "goal": "STEP", "instructions": ["Go."]},
        "state": {"x": counter, "y": counter, "z": counter},
        "functions": {
            "STEP": {"category": "action_execution", "requires": "x < 3", "effect": {"x": "x + 1"}},
            "WAIT": {"category": "action_execution", "requires": "x >= 1"},
            "HALT": {"category": "action_execution", "requires": "x == 3"},
        },
        "properties": [
            {
                "id": "ends",
                "kind": "terminates",
                "terminal": "x >= 3",
                "measure": "3 - x",
                "within": 3,
            },
            {"id": "grows", "kind": "step", "relation": "next(x) > x"},
            {"id": "x-in-range", "kind": "invariant", "always": "x <= 3"},
        ],
    }


@pytest.mark.parametrize("k_max", [0, 3])
def test_a_stuttering_step_refutes_a_step_property(k_max: int) -> None:
    report = prove(load_spec(counters()), SolverOptions(k_max=k_max))
    for pid in ("ends", "grows"):
        r = report.result(pid)
        assert r.verdict is Verdict.REFUTED, (pid, r.message)
        assert r.trace is not None
        steps = r.trace.steps
        # the counterexample is STEP, then WAIT from the state STEP reached, which stays there
        assert [s.action for s in steps[:-1]] == ["STEP", "WAIT"]
        assert steps[-1].state == steps[-2].state == {"x": 1, "y": 0, "z": 0}
    # a state property is untouched: its violating state differs from the earlier ones anyway
    assert report.result("x-in-range").verdict is Verdict.PROVED


def test_a_stutter_cannot_be_certified_either() -> None:
    # the certificate the old prover wrote for this spec: both properties PROVED at k = 0
    spec = load_spec(counters())
    report = prove(spec)
    forged = Certificate.from_report(report)
    honest = load_spec(
        {
            **counters(),
            "functions": {
                "STEP": {
                    "category": "action_execution",
                    "requires": "x < 3",
                    "effect": {"x": "x + 1"},
                },
                "WAIT": {"category": "action_execution", "requires": "false"},
                "HALT": {"category": "action_execution", "requires": "false"},
            },
        }
    )
    parts = {p.id: p.parts for p in Certificate.from_report(prove(honest)).properties}
    assert parts["ends"] and parts["grows"]
    props = [
        p.model_copy(update={"verdict": "PROVED", "parts": parts[p.id]})
        if p.id in ("ends", "grows")
        else p
        for p in forged.properties
    ]
    forged = forged.model_copy(update={"properties": props, "verdict": "PROVED"})
    forged = forged.model_copy(update={"content_sha256": forged.computed_hash()})
    result = certify(forged, spec)
    failed = {a.obligation.id for a in result.failed}
    assert {"ends/decreases/step k=0", "grows/main/step k=0"} <= failed
    assert all(a.answer == "sat" for a in result.failed)


def test_the_gate_does_not_start_on_a_spec_whose_bound_a_stutter_breaks() -> None:
    spec = load_spec(counters())
    # the run the proof must account for: STEP, then ten WAITs, never terminal
    gate = Gate.from_spec(spec, allow_unverified=True, clock=lambda: 0.0)
    proposal = "<think>t</think><answer>a</answer><function>{}</function>"
    for name in ["STEP"] + ["WAIT"] * 10:
        d = gate.check({**gate.controlled, "timestamp": 0.0}, proposal.format(name))
        assert d.allowed, (name, d.reasons)
    assert gate.controlled == {"x": 1, "y": 0, "z": 0}
    # so "terminates within 3" is false, and a gate that re-proves the spec refuses to start
    with pytest.raises(CertificateError, match=r"ends: REFUTED"):
        Gate.from_spec(spec, reprove=True, clock=lambda: 0.0)
