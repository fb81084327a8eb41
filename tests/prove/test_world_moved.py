"""A world-moved re-ask keeps safety, and ``prove`` says so (``wf:world-moved-keeps-invariants``).

Issue 22: a world-moved rejection executes nothing and ``Loop`` asks again; the model's steps
each take an action, so "nothing executed, the environment moved" was no part of the proof.
The check proves every proved safety property survives such a step, and refutes a spec whose
invariant holds only because every function keeps resetting what the environment changes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.prove.certificate import Certificate, check_certificate
from medvla_safety.analysis.prove.world_moved import NOTHING_EXECUTED, WORLD_MOVED_CHECK
from medvla_safety.errors import CertificateError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.spec import load_spec
from tests.conftest import SPEC_PATH, tiny_spec

INVARIANT = "vented implies pressure <= 1"
runner = CliRunner()


def vent_spec(
    *, relief_valve: bool = False, invariant: bool = True, step: str | None = None
) -> dict[str, Any]:
    """Venting keeps the pressure low: VENT sets it to 0, and it creeps up by 1 per cycle.

    ``vented implies pressure <= 1`` holds on every step of the model (each step either vents
    or clears ``vented``), but not when nothing executes for a cycle, unless a relief valve
    holds the pressure while vented.
    """
    doc = tiny_spec(
        "venting",
        {
            "vented": {"type": "bool", "kind": "controlled", "initial": False},
            "pressure": {"type": "int", "range": [0, 10]},
            "stopped": {"type": "bool"},
        },
        {
            "VENT": {"requires": "not stopped", "effect": {"vented": True, "pressure": 0}},
            "STOP": {
                "category": "safety_control",
                "requires": "true",
                "effect": {"stopped": True, "vented": False},
            },
        },
        halt="STOP",
        goal="VENT",
    )
    doc["operator"] = {
        "reset": {"requires": "stopped", "effect": {"stopped": False, "vented": False}}
    }
    doc["init"] = ["not stopped"]
    doc["environment"] = [
        {"id": "pressure-creeps", "rule": "next(pressure) <= pressure + 1"},
        {"id": "stop-holds", "rule": "stopped implies next(stopped)"},
    ]
    if relief_valve:
        doc["environment"].append(
            {"id": "relief-valve", "rule": "vented implies next(pressure) <= 1"}
        )
    doc["properties"] = []
    if invariant:
        doc["properties"].append(
            {"id": "vented-means-low", "kind": "invariant", "always": INVARIANT}
        )
    if step is not None:
        doc["properties"].append({"id": "creeps-slowly", "kind": "step", "relation": step})
    return doc


def even_spec(*, strengthened: bool = False) -> dict[str, Any]:
    """``x != 3``, proved at k = 2 (x only ever steps by 2 from 0), but not inductive alone."""
    doc = tiny_spec(
        "even-steps",
        {
            "x": {"type": "int", "kind": "controlled", "range": [0, 6], "initial": 0},
            "stopped": {"type": "bool"},
        },
        {
            "STEP": {"requires": "x <= 4 and not stopped", "effect": {"x": "x + 2"}},
            "STOP": {"category": "safety_control", "requires": "true", "effect": {"stopped": True}},
        },
        halt="STOP",
        goal="STEP",
    )
    doc["environment"] = [{"id": "stop-holds", "rule": "stopped implies next(stopped)"}]
    doc["properties"] = [{"id": "never-three", "kind": "invariant", "always": "x != 3"}]
    if strengthened:
        even = "x == 0 or x == 2 or x == 4 or x == 6"
        doc["properties"].insert(0, {"id": "even", "kind": "invariant", "always": even})
    return doc


def write(tmp_path: Path, doc: dict[str, Any]) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def test_an_invariant_kept_only_by_the_functions_is_refuted_with_a_counterexample() -> None:
    report = prove(load_spec(vent_spec()))
    # the invariant itself, the reset and every other check are PROVED: only a step in which
    # nothing executes takes the run outside it
    assert report.result("vented-means-low").verdict is Verdict.PROVED
    assert report.result("wf:reset-keeps-invariants").verdict is Verdict.PROVED
    r = report.result(WORLD_MOVED_CHECK)
    assert r.verdict is Verdict.REFUTED, r.message
    assert report.exit_code == 1
    assert "vented-means-low" in r.message
    assert r.trace is not None and len(r.trace.steps) == 2
    before, after = r.trace.steps
    assert before.action == NOTHING_EXECUTED and after.action is None
    # nothing executed: the controlled variable is kept, the environment moved by its rules
    assert before.state["vented"] is after.state["vented"] is True
    assert after.state["pressure"] == 2 and before.state["pressure"] == 1
    assert INVARIANT in "\n".join(r.trace.explanation)
    others = {x.id: x.verdict for x in report.results if x.id != WORLD_MOVED_CHECK}
    assert set(others.values()) == {Verdict.PROVED}, others


def test_an_invariant_the_environment_keeps_too_is_proved_naming_the_rule() -> None:
    report = prove(load_spec(vent_spec(relief_valve=True)))
    r = report.result(WORLD_MOVED_CHECK)
    assert r.verdict is Verdict.PROVED, r.message
    assert report.exit_code == 0
    # the valve alone keeps the pressure while nothing executes (the lemma is not needed)
    assert r.core == ("env:relief-valve",)


def test_a_step_property_is_kept_across_the_step_in_which_nothing_executes() -> None:
    # proved on every step of the model (each vents, or clears 'vented'), but after nothing
    # executed the pressure of a vented line may have crept up
    step = "next(vented) implies next(pressure) <= 1"
    report = prove(load_spec(vent_spec(invariant=False, step=step)))
    assert report.result("creeps-slowly").verdict is Verdict.PROVED
    r = report.result(WORLD_MOVED_CHECK)
    assert r.verdict is Verdict.REFUTED, r.message
    assert "creeps-slowly" in r.message
    assert r.trace is not None and step in "\n".join(r.trace.explanation)
    # with the relief valve the environment keeps it on its own
    kept = prove(load_spec(vent_spec(invariant=False, step=step, relief_valve=True)))
    assert kept.result(WORLD_MOVED_CHECK).verdict is Verdict.PROVED


def test_properties_that_are_not_inductive_together_are_unknown_with_the_step() -> None:
    # a state a re-ask leads to satisfies the proved properties but need not be reachable
    # without re-asks, so the k = 2 proof says nothing of it: x = 1 satisfies x != 3, and STEP
    # leads from it to 3. Not a counterexample (x = 1 is unreachable): UNKNOWN, never PROVED
    report = prove(load_spec(even_spec()))
    assert report.result("never-three").verdict is Verdict.PROVED
    assert report.result("never-three").k == 2
    r = report.result(WORLD_MOVED_CHECK)
    assert r.verdict is Verdict.UNKNOWN, r.message
    assert report.exit_code == 2
    assert r.reason_unknown is not None and "not inductive" in r.reason_unknown
    assert r.trace is not None and r.trace.kind == "counterexample-to-induction"
    before, after = r.trace.steps
    assert (before.state["x"], before.action, after.state["x"]) == (1, "STEP", 3)
    # the invariant that makes them inductive settles it
    fixed = prove(load_spec(even_spec(strengthened=True)))
    assert fixed.result(WORLD_MOVED_CHECK).verdict is Verdict.PROVED
    assert fixed.exit_code == 0


def test_a_step_that_cannot_change_the_state_needs_no_induction() -> None:
    # only controlled variables: nothing executed leaves the run in the (reachable) state it
    # was in, so the k = 2 proof covers it as it is
    from medvla_safety.analysis.certify import certify
    from medvla_safety.analysis.prove.solver import SolverOptions
    from tests.prove.test_prove import TWO_STEP

    spec = load_spec(TWO_STEP)
    report = prove(spec, SolverOptions(k_max=2, spacer=False), recheck=False)
    assert report.result("never-a").k == 2
    r = report.result(WORLD_MOVED_CHECK)
    assert r.verdict is Verdict.PROVED, r.message
    assert [h.method for h in r.parts] == ["nothing-moves"]
    checked = certify(Certificate.from_report(report), spec)
    assert checked.ok
    answers = {a.obligation.id: a.answer for a in checked.answers}
    assert answers[f"{WORLD_MOVED_CHECK}/main/nothing moves"] == "unsat"
    # a forged 'nothing moves' for a spec whose environment moves something is caught
    moving = load_spec(vent_spec(relief_valve=True))
    cert = Certificate.from_report(prove(moving, recheck=False))
    props = [
        p.model_copy(update={"parts": [p.parts[0].model_copy(update={"method": "nothing-moves"})]})
        if p.id == WORLD_MOVED_CHECK
        else p
        for p in cert.properties
    ]
    forged = cert.model_copy(update={"properties": props})
    forged = forged.model_copy(update={"content_sha256": forged.computed_hash()})
    bad = certify(forged, moving)
    assert [(a.obligation.id, a.answer) for a in bad.failed] == [
        (f"{WORLD_MOVED_CHECK}/main/nothing moves", "sat")
    ]


def test_an_undecided_check_is_unknown_never_proved(monkeypatch: pytest.MonkeyPatch) -> None:
    from medvla_safety._z3 import z3
    from medvla_safety.analysis.prove import world_moved

    class Undecided:  # the solver answers 'unknown' (a timeout) to this check's queries only
        @staticmethod
        def check(solver: Any, literals: Any) -> Any:
            return z3.unknown

    monkeypatch.setattr(world_moved, "z3_terms", Undecided)
    report = prove(load_spec(vent_spec(relief_valve=True)), recheck=False)
    assert report.result("vented-means-low").verdict is Verdict.PROVED
    r = report.result(WORLD_MOVED_CHECK)
    assert r.verdict is Verdict.UNKNOWN and r.reason_unknown
    assert "vented-means-low" in r.reason_unknown
    assert report.exit_code == 2


def test_the_shipped_specs_prove_it() -> None:
    for path in (SPEC_PATH, SPEC_PATH.with_name("vial_pick_place.yaml")):
        r = prove(load_spec(path), recheck=False).result(WORLD_MOVED_CHECK)
        assert r.verdict is Verdict.PROVED, (path.name, r.message)
        assert any(c.startswith("lemma:") for c in r.core), r.core


def test_the_cli_prints_the_counterexample_and_exits_1(tmp_path: Path) -> None:
    r = runner.invoke(app, ["prove", str(write(tmp_path, vent_spec()))])
    assert r.exit_code == 1, r.output
    assert WORLD_MOVED_CHECK in r.output and "REFUTED" in r.output
    assert NOTHING_EXECUTED in r.output and INVARIANT in r.output
    good = write(tmp_path, vent_spec(relief_valve=True))
    r = runner.invoke(app, ["prove", str(good), "--format", "json"])
    assert r.exit_code == 0, r.output
    verdicts = {x["id"]: x["verdict"] for x in json.loads(r.stdout)["results"]}
    assert verdicts[WORLD_MOVED_CHECK] == "PROVED"


def test_a_gate_refuses_to_start_on_a_spec_whose_re_ask_is_refuted() -> None:
    with pytest.raises(CertificateError, match=WORLD_MOVED_CHECK):
        Gate.from_spec(load_spec(vent_spec()), reprove=True)


def test_a_certificate_without_the_check_does_not_cover_the_spec() -> None:
    spec = load_spec(vent_spec(relief_valve=True))
    cert = Certificate.from_report(prove(spec, recheck=False))
    check_certificate(cert, spec.ref, [p.id for p in spec.properties])
    kept = [p for p in cert.properties if p.id != WORLD_MOVED_CHECK]
    cut = cert.model_copy(update={"properties": kept})
    with pytest.raises(CertificateError, match=f"does not cover properties.*{WORLD_MOVED_CHECK}"):
        check_certificate(cut, spec.ref, [p.id for p in spec.properties])
