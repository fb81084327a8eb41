"""``prove`` has cvc5 re-check its PROVED verdicts: a disagreement fails the run itself."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from medvla_safety._z3 import z3
from medvla_safety.analysis.certify.check import Answer
from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import load_spec
from tests.prove.test_steps_complete import BLOCKED


def twins(with_lemma: bool) -> dict[str, Any]:
    """x and y count up together; 'at-5' is proved with the lemma 'same' (x == y)."""
    counter = {"type": "int", "kind": "controlled", "range": [0, 10], "initial": 0}
    props: list[dict[str, Any]] = [
        {"id": "at-5", "kind": "invariant", "always": "x == 5 implies y == 5"}
    ]
    if with_lemma:
        props.insert(0, {"id": "same", "kind": "invariant", "always": "x == y"})
    step = {"category": "action_execution", "requires": ["x < 10", "y < 10"]}
    return {
        "id": "twins-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": "STEP", "goal": "STEP", "instructions": ["Go."]},
        "state": {"x": counter, "y": counter},
        "functions": {"STEP": {**step, "effect": {"x": "x + 1", "y": "y + 1"}}},
        "properties": props,
    }


def trusting_eliminate(enc: Any, formula: Any, timeout_ms: int, order: Any = ()) -> Any:
    """The old elimination: qe2's answer taken unchecked (``exists p: p == m and p <= 1``
    becomes true), so Z3 reports a blocked step complete."""
    pipeline = z3.Then(z3.Tactic("simplify", enc.ctx), z3.Tactic("qe2", enc.ctx))
    return enc.conj(f for g in pipeline(formula) for f in g)


@pytest.fixture
def wrong_z3(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("medvla_safety.analysis.prove.recovery.eliminate", trusting_eliminate)


def test_the_shipped_spec_is_rechecked_by_prove(spec: Any) -> None:
    report = prove(spec)
    rc = report.recheck
    assert rc is not None and rc.skipped is None and rc.agrees
    assert rc.obligations > 20 and rc.confirmed == rc.obligations and not rc.trusted
    assert report.verdict is Verdict.PROVED
    assert prove(spec, only=set(), recheck=False).recheck is None


@pytest.mark.usefixtures("wrong_z3")
def test_a_verdict_cvc5_refutes_is_not_proved() -> None:
    doc = BLOCKED["rule"][0]
    spec = load_spec(doc)
    # what the faulty Z3 says alone
    assert prove(spec, recheck=False).result("wf:steps-complete").verdict is Verdict.PROVED
    report = prove(spec)
    r = report.result("wf:steps-complete")
    assert r.verdict is Verdict.UNKNOWN and not r.parts
    assert "wf:steps-complete/main/no blocked step: a, b answered sat" in r.message
    assert report.exit_code == 2
    assert report.recheck is not None and len(report.recheck.disagreements) == 1


@pytest.mark.usefixtures("wrong_z3")
def test_prove_exits_non_zero_when_cvc5_disagrees(tmp_path: Path) -> None:
    path = tmp_path / "blocked.yaml"
    path.write_text(yaml.safe_dump(BLOCKED["rule"][0]))
    r = CliRunner().invoke(app, ["prove", str(path), "--format", "json"])
    assert r.exit_code == 2, r.output
    assert "the cvc5 re-check disagrees with Z3" in r.output
    body = r.output[r.output.index("{") :]
    verdicts = {x["id"]: x["verdict"] for x in json.loads(body)["results"]}
    assert verdicts["wf:steps-complete"] == "UNKNOWN"
    # without the re-check the faulty verdict would have passed
    r = CliRunner().invoke(app, ["prove", str(path), "--no-recheck"])
    assert r.exit_code == 0, r.output


def test_a_verdict_resting_on_an_unconfirmed_lemma_is_unconfirmed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from medvla_safety.analysis.certify import check

    real = check.run_cvc5

    def cvc5_rejects_same(ob: Any, timeout_ms: int = 10_000) -> Answer:
        if ob.property_id == "same":
            return Answer(ob, "sat", 0.0)
        return real(ob, timeout_ms)

    monkeypatch.setattr("medvla_safety.analysis.certify.run_cvc5", cvc5_rejects_same)
    report = prove(load_spec(twins(True)))
    assert "lemma:same" in prove(load_spec(twins(True)), recheck=False).result("at-5").core
    assert report.result("same").verdict is Verdict.UNKNOWN
    at5 = report.result("at-5")
    assert at5.verdict is Verdict.UNKNOWN
    assert "relies on lemma same" in at5.message


def test_without_cvc5_the_run_says_it_was_not_rechecked(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from medvla_safety.errors import MedVLAError

    monkeypatch.setitem(sys.modules, "cvc5", None)  # import cvc5 now raises ImportError
    spec = load_spec(twins(True))
    report = prove(spec)
    assert report.verdict is Verdict.PROVED
    assert report.recheck is not None and report.recheck.skipped is not None
    assert "cvc5 is not installed" in report.recheck.summary()
    with pytest.raises(MedVLAError, match="needs cvc5"):
        prove(spec, recheck=True)
