"""cvc5 re-checks ``wf:world-moved-keeps-invariants``: a step in which nothing executes."""

from __future__ import annotations

from pathlib import Path

import yaml
from typer.testing import CliRunner

from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.prove.certificate import Certificate, ProofPart
from medvla_safety.analysis.prove.world_moved import WORLD_MOVED_CHECK
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import load_spec
from tests.prove.test_world_moved import vent_spec

OBLIGATION = f"{WORLD_MOVED_CHECK}/main/nothing executed"
STEPS = f"{WORLD_MOVED_CHECK}/main/steps keep them"


def forged(cert: Certificate, core: list[str]) -> Certificate:
    """``cert`` with the world-moved check PROVED by ``core`` (the content hash recomputed)."""
    part = ProofPart(name="main", method="world-moved", core=core)
    props = [
        p.model_copy(update={"verdict": "PROVED", "parts": [part]})
        if p.id == WORLD_MOVED_CHECK
        else p
        for p in cert.properties
    ]
    out = cert.model_copy(update={"properties": props, "verdict": "PROVED"})
    return out.model_copy(update={"content_sha256": out.computed_hash()})


def test_the_proved_check_is_rechecked_by_cvc5() -> None:
    spec = load_spec(vent_spec(relief_valve=True))
    result = certify(Certificate.from_report(prove(spec, recheck=False)), spec)
    assert result.ok, result.failed
    answers = {a.obligation.id: a.answer for a in result.answers}
    assert answers[OBLIGATION] == answers[STEPS] == "unsat"


def test_a_forged_proof_of_a_refuted_re_ask_is_caught() -> None:
    spec = load_spec(vent_spec())
    report = prove(spec, recheck=False)
    assert report.result(WORLD_MOVED_CHECK).verdict is Verdict.REFUTED
    # the model's steps keep the invariant (VENT resets the pressure, it creeps by 1); the step
    # in which nothing executes does not
    core = ["env:pressure-creeps", "lemma:vented-means-low"]
    result = certify(forged(Certificate.from_report(report), core), spec)
    assert [(a.obligation.id, a.answer) for a in result.failed] == [(OBLIGATION, "sat")]


def test_a_core_without_the_rule_the_proof_needs_is_caught() -> None:
    spec = load_spec(vent_spec(relief_valve=True))
    honest = Certificate.from_report(prove(spec, recheck=False))
    assert certify(forged(honest, ["env:relief-valve"]), spec).ok
    result = certify(forged(honest, []), spec)  # the relief valve left out of the core
    assert [(a.obligation.id, a.answer) for a in result.failed] == [
        (OBLIGATION, "sat"),
        (STEPS, "sat"),
    ]


def test_a_certificate_without_the_check_fails_to_certify(tmp_path: Path) -> None:
    doc = vent_spec(relief_valve=True)
    spec = load_spec(doc)
    honest = Certificate.from_report(prove(spec, recheck=False))
    kept = [p for p in honest.properties if p.id != WORLD_MOVED_CHECK]
    cut = honest.model_copy(update={"properties": kept})
    cut = cut.model_copy(update={"content_sha256": cut.computed_hash()})
    result = certify(cut, spec)
    assert not result.failed  # every obligation it has holds; what it lacks is not proved
    assert not result.ok
    assert [v.rsplit(": ", 1)[0] for v in result.not_proved] == [WORLD_MOVED_CHECK]
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    cut.write(tmp_path / "cert.json")
    r = CliRunner().invoke(app, ["certify", str(tmp_path / "cert.json"), "--spec", str(spec_path)])
    assert r.exit_code == 1, r.output
    assert f"NOT PROVED {WORLD_MOVED_CHECK}: not in the certificate" in r.output
