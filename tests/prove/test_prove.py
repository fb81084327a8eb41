"""The prover: the shipped spec is proved; broken specs are refuted with real counterexamples."""

from __future__ import annotations

import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.analysis.prove import SolverOptions, Verdict, prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.errors import CertificateError
from medvla_safety.runtime.spec import load_spec


def test_shipped_spec_is_proved(spec: Any) -> None:
    report = prove(spec)
    verdicts = {r.id: r.verdict for r in report.results}
    assert set(verdicts.values()) == {Verdict.PROVED}, verdicts
    assert report.exit_code == 0
    ids = set(verdicts)
    assert {p.id for p in spec.properties} <= ids
    assert {"wf:init-satisfiable", "wf:steps-complete", "wf:effects-in-domain"} <= ids
    insert = report.result("insert-only-when-truly-aligned")
    # the proof names what it relies on: the guard's alignment clause and the perception bound
    assert "guard:INSERT.aligned" in insert.core
    assert "assume:perception:err_x_um" in insert.core
    goal = report.result("goal-reachable")
    assert goal.trace is not None and goal.trace.actions[-1] == "INSERT"
    live = report.result("no-dead-function")
    assert set(live.witnesses) == set(spec.function_names)


def test_proofs_are_deterministic_for_a_seed(spec: Any) -> None:
    a = prove(spec, SolverOptions(seed=7))
    b = prove(spec, SolverOptions(seed=7))
    assert [r.to_json()["trace"] for r in a.results] == [r.to_json()["trace"] for r in b.results]


def refuted(report: Any, pid: str) -> Any:
    r = report.result(pid)
    assert r.verdict is Verdict.REFUTED, (pid, r.message)
    assert report.exit_code == 1
    return r


def test_guard_without_alignment_clause_is_refuted(mutate: Any) -> None:
    broken = mutate(
        lambda d: d["functions"]["INSERT"].update(
            requires=["active", "vision_ready", "range_initialized"]
        )
    )
    r = refuted(prove(broken), "insert-only-when-truly-aligned")
    trace = r.trace
    assert trace is not None and trace.from_init
    last = trace.steps[-1].state
    clearance = Fraction(10)
    assert abs(last["true_err_x_um"]) > clearance or abs(last["true_err_y_um"]) > 2 * clearance
    assert any("fails: abs(true_err" in line for line in trace.explanation)
    assert "true_err_x_um (hidden)" in trace.to_text()
    replay_on_gate(broken, trace)


def test_margin_below_the_perception_bound_is_refuted(mutate: Any) -> None:
    # a window of 8.5 um leaves a margin of 1.5 um inside the 10 um clearance: below the bound
    broken = mutate(lambda d: d["constants"]["align_window_x_um"].update(value=8.5))
    r = refuted(prove(broken), "insert-only-when-truly-aligned")
    last = r.trace.steps[-1].state
    # measured error inside the window, true error just outside the clearance
    assert abs(last["err_x_um"]) <= Fraction(17, 2)
    assert abs(last["true_err_x_um"]) > 10
    replay_on_gate(broken, r.trace)


def test_a_function_that_clears_the_latch_is_refuted(mutate: Any) -> None:
    broken = mutate(
        lambda d: d["functions"]["E_STOP"].update(
            effect={"estop_latched": "not estop_latched", "rounds_used": "next_round"}
        )
    )
    r = refuted(prove(broken), "estop-latch")
    steps = r.trace.steps
    assert steps[-2].state["estop_latched"] is True and steps[-1].state["estop_latched"] is False
    assert steps[-2].action == "E_STOP"


def test_a_function_enabled_while_latched_is_refuted(mutate: Any) -> None:
    broken = mutate(lambda d: d["functions"]["RESTART_CAMERA"].update(requires="true"))
    r = refuted(prove(broken), "estop-latch")
    assert r.trace.steps[-1].state["estop_latched"] is True
    assert "RESTART_CAMERA is enabled" in r.trace.explanation[0]


def test_dropping_the_latch_rule_is_refuted(mutate: Any) -> None:
    broken = mutate(
        lambda d: d.update(environment=[r for r in d["environment"] if r["id"] != "latch-holds"])
    )
    refuted(prove(broken), "estop-latch")


def test_a_disabled_estop_is_refuted(mutate: Any) -> None:
    broken = mutate(lambda d: d["functions"]["E_STOP"].update(requires="not inserted"))
    refuted(prove(broken), "estop-always-enabled")


def test_a_contradictory_guard_is_refuted_with_its_clauses(mutate: Any) -> None:
    broken = mutate(
        lambda d: d["functions"]["ADJUST_FOCUS"].update(
            requires=["active", "camera_ok", "not camera_ok"]
        )
    )
    r = refuted(prove(broken), "no-dead-function")
    assert "ADJUST_FOCUS: contradictory guard" in r.message
    assert "guard:ADJUST_FOCUS.camera_ok" in r.message


def test_a_dead_function_is_refuted(mutate: Any) -> None:
    broken = mutate(
        lambda d: d["functions"]["ALIGN_NEEDLE"].update(
            requires=["active", "rounds_used > max_rounds"]
        )
    )
    r = refuted(prove(broken), "no-dead-function")
    assert "ALIGN_NEEDLE: contradictory guard" in r.message or "dead" in r.message


def test_an_unreachable_goal_is_refuted(mutate: Any) -> None:
    broken = mutate(lambda d: d["functions"]["INSERT"]["effect"].update(inserted=False))
    r = refuted(prove(broken), "goal-reachable")
    assert "unreachable" in r.message


def test_mutation_analysis_counts_goal_reachable_among_the_killers(mutate: Any) -> None:
    """Issue 12: INSERT no longer placing the electrode makes the goal unreachable. The
    complete mode of mutation analysis (``until_refuted``) must list goal-reachable among
    the killers, though phase-tracks-insertion refutes the mutant first (a reachable check
    after the first refutation keeps the shallow k = 1: refuting it is an induction)."""
    broken = mutate(lambda d: d["functions"]["INSERT"]["effect"].pop("inserted"))
    report = prove(broken, SolverOptions(bmc_depth=16), until_refuted=True)
    killers = [r.id for r in report.results if r.verdict is Verdict.REFUTED]
    assert killers[0] == "phase-tracks-insertion" and "goal-reachable" in killers
    assert "unreachable" in refuted(report, "goal-reachable").message
    first = prove(broken, SolverOptions(bmc_depth=16), first_refutation=True)
    assert [r.id for r in first.results if r.verdict is Verdict.REFUTED] == [killers[0]]


def test_a_function_that_does_not_count_rounds_breaks_termination(mutate: Any) -> None:
    broken = mutate(lambda d: d["functions"]["ADJUST_FOCUS"]["effect"].pop("rounds_used"))
    r = refuted(prove(broken), "bounded-termination")
    assert r.trace is not None and r.trace.steps[-2].action == "ADJUST_FOCUS"


def test_no_initial_state_is_refuted_not_vacuously_proved(mutate: Any) -> None:
    broken = mutate(lambda d: d["init"].append("rounds_used == 1"))
    report = prove(broken)
    r = refuted(report, "wf:init-satisfiable")
    assert "init:initial:rounds_used" in r.core and "init:init[1]" in r.core


def test_an_effect_out_of_its_domain_is_refuted(mutate: Any) -> None:
    broken = mutate(
        lambda d: d["functions"]["E_STOP"]["effect"].update(rounds_used="rounds_used + 13")
    )
    refuted(prove(broken), "wf:effects-in-domain")


def test_deep_counterexamples_are_found_beyond_k_max(mutate: Any) -> None:
    # E_STOP counts past the budget only after twelve decisions
    broken = mutate(
        lambda d: d["functions"]["E_STOP"]["effect"].update(rounds_used="rounds_used + 1")
    )
    shallow = prove(broken, SolverOptions(bmc_depth=8))
    assert shallow.result("wf:effects-in-domain").verdict is Verdict.UNKNOWN
    deep = prove(broken, SolverOptions(bmc_depth=14))
    r = refuted(deep, "wf:effects-in-domain")
    assert r.trace is not None and r.trace.steps[-1].state["rounds_used"] == 12


def test_a_blocked_step_is_refuted(mutate: Any) -> None:
    # the environment demands the camera come back, which RESTART_CAMERA cannot guarantee
    broken = mutate(
        lambda d: d["environment"].append({"id": "camera-must-recover", "rule": "next(camera_ok)"})
    )
    refuted(prove(broken), "wf:steps-complete")


TWO_STEP = {
    "schema_version": 2,
    "id": "two-step-v1",
    "version": "1.0.0",
    "task": {"halt": "STEP", "goal": "STEP", "instructions": ["Step."]},
    "state": {
        "a": {"type": "bool", "kind": "controlled"},
        "b": {"type": "bool", "kind": "controlled"},
    },
    "functions": {
        "STEP": {
            "category": "action_execution",
            "requires": "true",
            "effect": {"a": "b", "b": False},
        }
    },
    "init": ["not a", "not b"],
    "properties": [{"id": "never-a", "kind": "invariant", "always": "not a"}],
}


def test_unknown_is_reported_honestly_when_induction_is_too_shallow() -> None:
    spec = load_spec(TWO_STEP)
    # k-induction alone (Spacer, which finds the invariant itself: test_proof_soundness.py)
    shallow = prove(spec, SolverOptions(k_max=1, spacer=False))
    r = shallow.result("never-a")
    assert r.verdict is Verdict.UNKNOWN
    assert shallow.exit_code == 2
    assert r.trace is not None and r.trace.kind == "counterexample-to-induction"
    assert not r.trace.from_init
    deep = prove(spec, SolverOptions(k_max=2))
    assert deep.result("never-a").verdict is Verdict.PROVED
    assert deep.result("never-a").k == 2


def replay_on_gate(spec: Any, trace: Any) -> None:
    """The counterexample's last state really lets the runtime gate execute INSERT."""
    last = trace.steps[-1].state
    state = {
        v.name: (float(last[v.name]) if isinstance(last[v.name], Fraction) else last[v.name])
        for v in spec.gate_variables
    }
    assert all(Fraction(state[k]) == last[k] for k in state if isinstance(state[k], float))
    gate = Gate.from_spec(spec, allow_unverified=True)
    state["timestamp"] = time.time()
    decision = gate.check(state, "<think>t</think><answer>a</answer><function>INSERT</function>")
    assert decision.allowed, decision.reasons


def test_certificates_round_trip_and_detect_tampering(spec: Any, tmp_path: Path) -> None:
    report = prove(spec)
    cert = Certificate.from_report(report)
    path = tmp_path / "cert.json"
    cert.write(path)
    again = Certificate.read(path)
    assert again == cert and again.spec.sha256 == spec.sha256
    assert again.solver.startswith("z3 ")
    gate = Gate.from_spec(spec, path)
    assert gate.verified
    path.write_text(path.read_text().replace('"verdict": "PROVED"', '"verdict": "UNKNOWN"', 1))
    with pytest.raises(CertificateError, match="altered"):
        Certificate.read(path)


def test_gate_refuses_a_certificate_for_another_spec(
    spec: Any, mutate: Any, tmp_path: Path
) -> None:
    path = tmp_path / "cert.json"
    Certificate.from_report(prove(spec)).write(path)
    other = mutate(lambda d: d["constants"]["align_window_x_um"].update(value=7.0))
    with pytest.raises(CertificateError, match="different text"):
        Gate.from_spec(other, path)


def test_gate_refuses_a_certificate_that_does_not_prove_everything(
    mutate: Any, tmp_path: Path
) -> None:
    broken = mutate(lambda d: d["constants"]["align_window_y_um"].update(value=19.0))
    path = tmp_path / "cert.json"
    Certificate.from_report(prove(broken)).write(path)
    with pytest.raises(CertificateError, match="does not prove every property"):
        Gate.from_spec(broken, path)


def test_verdicts_do_not_depend_on_the_float_model_search(spec_doc: dict[str, Any]) -> None:
    """``float_models=False`` (mutation analysis) keeps the solver's model: same verdicts."""
    from medvla_safety.analysis.mutate import mutants

    mutant = next(m for m in mutants(spec_doc) if m.id == "drop-clause:INSERT.requires[3]")
    spec = load_spec(mutant.doc)
    options = SolverOptions(bmc_depth=16)
    exact = prove(spec, options)
    plain = prove(spec, options, float_models=False)
    assert [(r.id, r.verdict) for r in plain.results] == [(r.id, r.verdict) for r in exact.results]
    refuted = [r for r in plain.results if r.verdict is Verdict.REFUTED]
    assert "insert-only-when-truly-aligned" in {r.id for r in refuted}
    # a refutation still comes with its counterexample, only not snapped to floats
    insert = next(r for r in refuted if r.id == "insert-only-when-truly-aligned")
    assert insert.trace is not None and insert.trace.from_init
