"""What a PROVED verdict claims is true: termination bounds count decisions, proofs name the
hidden domains they rely on, counterexamples are floats, replay, lemmas, forged invariants."""

from __future__ import annotations

from typing import Any

from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.runtime.spec import load_spec


def counter(within: int, measure: str = "3 - x") -> dict[str, Any]:
    """x counts 0, 1, 2, 3; the run ends when x reaches 3, after exactly three decisions."""
    return {
        "id": "counter-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": "STEP", "goal": "STEP", "instructions": ["Go."]},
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
    "schema_version": 2,
    "version": "1.0.0",
    "task": {"halt": "GO", "goal": "GO", "instructions": ["Go."]},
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


def window(lo: str, hi: str) -> dict[str, Any]:
    """GO is enabled in a window of x narrower than any binary grid the prover tries first."""
    return {
        "id": "window-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": "GO", "goal": "GO", "instructions": ["Go."]},
        "constants": {"lo": float(lo), "hi": float(hi)},
        "state": {"x": {"type": "real", "range": [0, 1]}},
        "functions": {"GO": {"category": "action_execution", "requires": ["x >= lo", "x <= hi"]}},
        "properties": [{"id": "never-go", "kind": "action", "function": "GO", "only_if": "false"}],
    }


def test_counterexamples_are_floats_whenever_a_float_one_exists() -> None:
    from fractions import Fraction

    from medvla_safety import Gate

    spec = load_spec(window("0.1000000001", "0.1000000002"))
    r = prove(spec).result("never-go")
    assert r.verdict is Verdict.REFUTED and not r.rational_only
    assert r.trace is not None
    x = r.trace.steps[-1].state["x"]
    assert Fraction(float(x)) == x  # a float, so it replays exactly
    gate = Gate.from_spec(spec, allow_unverified=True)
    import time

    decision = gate.check(
        {"x": float(x), "timestamp": time.time()},
        "<think>t</think><answer>a</answer><function>GO</function>",
    )
    assert decision.allowed, decision.reasons


def test_a_refutation_over_the_rationals_only_is_labelled() -> None:
    # x == 1/10 exactly: no float is 1/10, so the gate (exact, fed floats) never enables GO
    spec = load_spec(window("0.1", "0.1"))
    r = prove(spec).result("never-go")
    assert r.verdict is Verdict.REFUTED
    assert r.rational_only
    assert "rationals only" in r.message
    assert r.trace is not None and r.trace.rational_only
    assert "rationals only" in r.trace.to_text()


def _insert_case(mutate: Any, tmp_path: Any) -> Any:
    from medvla_safety.analysis.fuzz.cases import trace_case, write_case

    broken = mutate(
        lambda d: d["functions"]["INSERT"].update(
            requires=["active", "vision_ready", "range_initialized"]
        )
    )
    r = prove(broken, only={"insert-only-when-truly-aligned"}).result(
        "insert-only-when-truly-aligned"
    )
    return write_case(trace_case(broken, r, plant="fake"), tmp_path, "trace")


def test_replay_reproduces_only_what_the_gate_allowed(mutate: Any, tmp_path: Any) -> None:
    import json

    from medvla_safety.analysis.fuzz.cases import replay

    path = _insert_case(mutate, tmp_path)
    assert replay(path).reproduced
    # the same case, but the gate now rejects the final INSERT (the camera is down)
    data = json.loads(path.read_text())
    data["steps"][-1]["state"]["camera_ok"] = False
    path.write_text(json.dumps(data))
    result = replay(path)
    assert result.got["steps"][-1]["allowed"] is False
    assert not result.reproduced, result.got


def test_replay_an_evaluation_error_is_not_a_violation(
    mutate: Any, tmp_path: Any, monkeypatch: Any
) -> None:
    import medvla_safety.analysis.fuzz.cases as cases
    import medvla_safety.runtime.expr.reference as reference
    from medvla_safety.analysis.fuzz.cases import read_case, replay

    path = _insert_case(mutate, tmp_path)
    loaded = cases._spec_of(read_case(path))
    monkeypatch.setattr(cases, "_spec_of", lambda case: loaded)

    def broken_evaluate(*args: Any, **kwargs: Any) -> Any:
        raise TypeError("cannot compare")

    monkeypatch.setattr(reference, "evaluate", broken_evaluate)
    result = replay(path)
    assert not result.reproduced
    assert result.got["errors"] and any("evaluation error" in n for n in result.notes)


def twins(with_lemma: bool) -> dict[str, Any]:
    """x and y count up together; 'at-5' holds because x == y, and is not 3-inductive."""
    props: list[dict[str, Any]] = [
        {"id": "at-5", "kind": "invariant", "always": "x == 5 implies y == 5"}
    ]
    if with_lemma:
        props.insert(0, {"id": "same", "kind": "invariant", "always": "x == y"})
    return {
        "id": "twins-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": "STEP", "goal": "STEP", "instructions": ["Go."]},
        "state": {
            "x": {"type": "int", "kind": "controlled", "range": [0, 10], "initial": 0},
            "y": {"type": "int", "kind": "controlled", "range": [0, 10], "initial": 0},
        },
        "functions": {
            "STEP": {
                "category": "action_execution",
                "requires": ["x < 10", "y < 10"],
                "effect": {"x": "x + 1", "y": "y + 1"},
            }
        },
        "properties": props,
    }


def test_a_spec_that_needed_a_lemma_proves_without_it() -> None:
    from medvla_safety.analysis.prove import SolverOptions

    with_lemma = prove(load_spec(twins(True)))
    assert with_lemma.result("at-5").verdict is Verdict.PROVED
    assert "lemma:same" in with_lemma.result("at-5").core
    spec = load_spec(twins(False))
    alone = prove(spec)
    r = alone.result("at-5")
    assert r.verdict is Verdict.PROVED, r.message
    assert r.parts[0].method == "invariant" and r.parts[0].invariant
    # the invariant Spacer found is re-checked by cvc5 (initiation, consecution, property)
    result = certify(Certificate.from_report(alone), spec)
    assert result.ok, [(a.obligation.id, a.answer) for a in result.failed] + list(result.untrusted)
    roles = {a.obligation.role for a in result.answers if a.obligation.property_id == "at-5"}
    assert roles == {"initiation", "consecution", "property"}
    # k-induction alone still cannot: honest UNKNOWN, never PROVED
    no_spacer = prove(spec, SolverOptions(spacer=False)).result("at-5")
    assert no_spacer.verdict is Verdict.UNKNOWN


def test_a_forged_invariant_is_caught() -> None:
    spec = load_spec(twins(False))
    cert = Certificate.from_report(prove(spec))
    props = [
        p.model_copy(update={"parts": [p.parts[0].model_copy(update={"invariant": "x <= 10"})]})
        if p.id == "at-5"
        else p
        for p in cert.properties
    ]
    forged = cert.model_copy(update={"properties": props})
    result = certify(forged.model_copy(update={"content_sha256": forged.computed_hash()}), spec)
    assert [a.obligation.id for a in result.failed] == ["at-5/main/property"]


def test_simple_path_induction_proves_what_plain_induction_cannot() -> None:
    from medvla_safety.analysis.prove import SolverOptions

    # c stays 0 for ever; the unreachable c = 1 may stay 1 or go to the bad c = 2, so plain
    # k-induction has the counterexample 1, 1, …, 1, 2 at every k; a simple path cannot repeat 1
    doc = {
        "id": "loop-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": "GO", "goal": "GO", "instructions": ["Go."]},
        "state": {"c": {"type": "int", "kind": "controlled", "range": [0, 2], "initial": 0}},
        "functions": {
            "IDLE": {"category": "action_execution", "requires": "c == 0"},
            "STAY": {"category": "action_execution", "requires": "c == 1"},
            "GO": {"category": "action_execution", "requires": "c == 1", "effect": {"c": 2}},
        },
        "properties": [{"id": "never-2", "kind": "invariant", "always": "c != 2"}],
    }
    spec = load_spec(doc)
    report = prove(spec, SolverOptions(k_max=2, spacer=False))
    r = report.result("never-2")
    assert r.verdict is Verdict.PROVED and r.k == 2, r.message
    assert r.parts[0].simple_path
    assert certify(Certificate.from_report(report), spec).ok
