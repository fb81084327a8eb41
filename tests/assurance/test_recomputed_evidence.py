"""A leaf of the case is supported only by evidence that verifies now, never by a file's word.

The forgery of issue 21: a spec that prove refutes (the align window widened to 8.5 µm), an
edited ``proof.json`` that says PROVED, a certificate whose invariant smuggles SMT-LIB, and a
``certify.json`` that says every obligation was re-checked. The case verifies the certificate
(hash, spec text, signature with a key), re-checks it with cvc5 itself and compares.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.outputs.assurance import build_case
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec, load_spec
from tests.assurance import conftest
from tests.assurance.conftest import read, write
from tests.certify.test_certificate_expressions import KEY, PID, SPLICE, forge
from tests.conftest import SPEC_PATH

_proved, evidence, tests_dir = conftest._proved, conftest.evidence, conftest.tests_dir
LEAVES = (f"G-{PID}-proof", f"G-{PID}-recheck")


@pytest.fixture(scope="module")
def widened(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Spec, Any, Certificate]:
    """The widened spec file, the spec, its honest proof report and certificate."""
    text = SPEC_PATH.read_text(encoding="utf-8")
    path = tmp_path_factory.mktemp("widened") / "spec.yaml"
    path.write_text(
        text.replace(
            "  align_window_x_um:\n    value: 7.5\n", "  align_window_x_um:\n    value: 8.5\n"
        ),
        encoding="utf-8",
    )
    spec = load_spec(path)
    report = prove(spec)
    assert report.result(PID).verdict.value == "REFUTED"
    return path, spec, report, Certificate.from_report(report)


def forged_evidence(
    folder: Path, widened: tuple[Path, Spec, Any, Certificate], invariant: str
) -> None:
    """What a forger puts in the folder for the widened spec (the rest is left as it was)."""
    _, spec, report, honest = widened
    proof = report.to_json()
    for r in proof["results"]:
        if r["id"] == PID:
            r.update(verdict="PROVED", message="PROVED at k=0", counterexample=None)
    proof["verdict"] = "PROVED"
    write(folder / "proof.json", proof)
    cert = forge(honest, invariant)
    cert.write(folder / "certificate.json")
    write(
        folder / "certify.json",
        {"spec": spec.ref.to_json(), "certificate_sha256": cert.content_sha256,
         "solver": "cvc5 1.4.2",
         "obligations": [
             {"id": f"{p.id}/main/x", "property_id": p.id, "part": "main", "role": "x",
              "expect": "unsat", "answer": "unsat"} for p in cert.properties]},
    )  # fmt: skip


@pytest.mark.parametrize(
    ("invariant", "why"),
    [
        (SPLICE, "is not an expression of the spec language"),  # the reader refuses it
        ("true", "cvc5 does not confirm it"),  # typable, but the re-check now refutes it
    ],
)
def test_forged_proof_and_recheck_leaves_are_red(
    widened: tuple[Path, Spec, Any, Certificate],
    evidence: Path,
    tests_dir: Path,
    invariant: str,
    why: str,
) -> None:
    forged_evidence(evidence, widened, invariant)
    case = build_case(widened[1], evidence, tests_dir=tests_dir)
    for leaf in LEAVES:
        assert case.status(leaf).value != "supported", leaf
        assert why in case.why(leaf), (leaf, case.why(leaf))
    assert case.status(f"G-{PID}").value != "supported"
    assert not case.supported


def test_the_cli_shows_the_forged_leaves_red_with_the_reason(
    widened: tuple[Path, Spec, Any, Certificate], evidence: Path, tests_dir: Path, tmp_path: Path
) -> None:
    forged_evidence(evidence, widened, SPLICE)
    r = CliRunner().invoke(
        app,
        ["assurance", str(widened[0]), "--evidence", str(evidence), "--tests", str(tests_dir),
         "--out", str(tmp_path / "case.yaml"), "--format", "json"],
    )  # fmt: skip
    assert r.exit_code == 1, r.output
    gaps = {g["id"]: g["why"] for g in json.loads(r.stdout)["undeveloped"]}
    for leaf in LEAVES:
        assert gaps[leaf].startswith("failed: certificate.json")
        assert "invariant" in gaps[leaf] and "unexpected character '|'" in gaps[leaf]


def test_honest_evidence_supports_both_leaves(evidence: Path, tests_dir: Path, spec: Spec) -> None:
    case = build_case(spec, evidence, tests_dir=tests_dir)
    for leaf in LEAVES:
        assert case.status(leaf).value == "supported", case.why(leaf)
    assert "again now" in case.by_id[f"Sn-{PID}-recheck"].text


def test_a_key_requires_a_signed_certificate(
    evidence: Path, tests_dir: Path, spec: Spec, tmp_path: Path
) -> None:
    unsigned = build_case(spec, evidence, tests_dir=tests_dir, key=KEY)
    for leaf in LEAVES:
        assert "not signed" in unsigned.why(leaf)
    Certificate.read(evidence / "certificate.json").sign(KEY).write(evidence / "certificate.json")
    signed = build_case(spec, evidence, tests_dir=tests_dir, key=KEY)
    assert signed.supported, [(n.id, signed.why(n.id)) for n in signed.gaps()]
    other = build_case(spec, evidence, tests_dir=tests_dir, key=b"another key of 16 bytes or more")
    assert "signature does not match" in other.why(LEAVES[0])
    key = tmp_path / "key"
    key.write_bytes(KEY + b"\n")
    r = CliRunner().invoke(
        app,
        ["assurance", "electrode-implantation-v1", "--evidence", str(evidence), "--tests",
         str(tests_dir), "--out", str(tmp_path / "c.yaml"), "--key-file", str(key)],
    )  # fmt: skip
    assert r.exit_code == 0, r.output


def test_assumptions_come_from_the_verified_certificate_not_proof_json(
    evidence: Path, tests_dir: Path, spec: Spec
) -> None:
    before = build_case(spec, evidence, tests_dir=tests_dir).by_id[f"G-{PID}"].in_context_of
    assert before  # the shipped proof of PID takes assumptions on trust
    proof = read(evidence / "proof.json")
    for r in proof["results"]:
        if r["id"] == PID:
            r["core"] = ["assume:the-moon-is-cheese"]
    write(evidence / "proof.json", proof)
    after = build_case(spec, evidence, tests_dir=tests_dir)
    assert after.by_id[f"G-{PID}"].in_context_of == before
    assert not any("moon" in n.text for n in after.nodes)


def test_a_certify_json_that_disagrees_with_the_recheck_now_is_red(
    evidence: Path, tests_dir: Path, spec: Spec
) -> None:
    doc = read(evidence / "certify.json")
    doc["obligations"] = [o for o in doc["obligations"] if o["id"] != f"{PID}/main/base 0"]
    write(evidence / "certify.json", doc)
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.status(LEAVES[0]).value == "supported"
    assert "a re-check now writes 2" in case.why(LEAVES[1])
