"""Issue 11's prover-side holes: each test fails on the old prover and passes by design."""

from __future__ import annotations

from typing import Any

from medvla_safety.certify import certify
from medvla_safety.prove import Verdict, prove
from medvla_safety.prove.certificate import Certificate
from medvla_safety.spec import load_spec


def counter(within: int, measure: str = "3 - x") -> dict[str, Any]:
    """x counts 0, 1, 2, 3; the run ends when x reaches 3, after exactly three decisions."""
    return {
        "id": "counter-v1",
        "version": "1.0.0",
        "state": {"x": {"type": "int", "kind": "controlled", "range": [0, 3], "initial": 0}},
        "functions": {
            "STEP": {"category": "action_execution", "requires": "x < 3", "effect": {"x": "x + 1"}}
        },
        "properties": [
            {
                "id": "ends",
                "kind": "terminates",
                "terminal": "x >= 3",
                "measure": measure,
                "within": within,
            }
        ],
    }


def test_terminates_within_n_means_n_decisions() -> None:
    # measure 2 - x is 0 at x = 2, a non-terminal state: "within 2" would be a lie
    short = prove(load_spec(counter(2, "2 - x")))
    r = short.result("ends")
    assert r.verdict is Verdict.REFUTED, r.message
    assert r.trace is not None and r.trace.steps[-1].state["x"] == 2
    # the checker reads "within" the same way: a forged PROVED verdict does not re-check
    honest = load_spec(counter(3))
    parts = next(
        p for p in Certificate.from_report(prove(honest)).properties if p.id == "ends"
    ).parts
    forged = Certificate.from_report(short)
    props = [
        p.model_copy(update={"verdict": "PROVED", "parts": parts}) if p.id == "ends" else p
        for p in forged.properties
    ]
    forged = forged.model_copy(update={"properties": props, "verdict": "PROVED"})
    result = certify(forged, load_spec(counter(2, "2 - x")))
    assert [a.obligation.id for a in result.failed] == ["ends/positive/step k=0"]
    # the honest bound proves, and cvc5 re-checks it
    spec = load_spec(counter(3))
    report = prove(spec)
    assert report.result("ends").verdict is Verdict.PROVED
    assert "within 3 decisions" in report.result("ends").message
    assert certify(Certificate.from_report(report), spec).ok


def test_the_shipped_termination_bound_still_proves(spec: Any) -> None:
    r = prove(spec, only={"bounded-termination"}).result("bounded-termination")
    assert r.verdict is Verdict.PROVED, r.message


HIDDEN_DOMAIN = {
    "id": "hidden-domain-v1",
    "version": "1.0.0",
    "state": {
        "m": {
            "type": "real",
            "range": [-10, 10],
            "measures": "h",
            "error_bound": 1,
        },
        "h": {"type": "real", "kind": "hidden", "range": [-2, 2]},
        "done": {"type": "bool", "kind": "controlled", "initial": False},
    },
    "functions": {
        "GO": {
            "category": "action_execution",
            "requires": "not done",
            "effect": {"done": True, "h": "any"},
        }
    },
    "properties": [
        # holds only because the world keeps h within [-2, 2]: nothing the gate checks
        {"id": "go-only-near", "kind": "action", "function": "GO", "only_if": "h <= 2"},
        {"id": "once", "kind": "invariant", "always": "done implies not enabled(GO)"},
    ],
}


def test_a_proof_names_the_hidden_domains_it_relies_on() -> None:
    spec = load_spec(HIDDEN_DOMAIN)
    report = prove(spec)
    near = report.result("go-only-near")
    assert near.verdict is Verdict.PROVED
    assert "assume:domain:h" in near.core
    assert "assume:domain:h" in near.assumptions
    # a proof that does not need it does not name it
    assert "assume:domain:h" not in report.result("once").core
    # and the core is re-checked: cvc5 confirms the proof with exactly these parts
    assert certify(Certificate.from_report(report), spec).ok


def test_the_shipped_insert_proof_lists_its_assumptions(spec: Any) -> None:
    r = prove(spec, only={"insert-only-when-truly-aligned"}).result(
        "insert-only-when-truly-aligned"
    )
    assert {"assume:perception:err_x_um", "assume:perception:err_y_um"} <= set(r.assumptions)
    assert all(a.startswith(("assume:", "env:")) for a in r.assumptions)
