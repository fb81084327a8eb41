"""``certify --out`` writes certify.json: the real cvc5 answers, tied to the certificate."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.certify.artefact import CertifyArtefact
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec

pytest.importorskip("cvc5")


def test_certify_writes_the_recheck_the_assurance_case_reads(spec: Spec, tmp_path: Path) -> None:
    cert = Certificate.from_report(prove(spec))
    cert.write(tmp_path / "certificate.json")
    out = tmp_path / "certify.json"
    result = CliRunner().invoke(
        app, ["certify", str(tmp_path / "certificate.json"), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    art = CertifyArtefact.read(out)
    assert art.ok and art.certificate_sha256 == cert.content_sha256
    assert art.spec == spec.ref
    for p in spec.properties:
        assert art.for_property(p.id), p.id
        assert all(o.ok for o in art.for_property(p.id))
    assert not art.untrusted_for(spec.properties[0].id)


def test_a_wrong_answer_or_a_trusted_part_is_not_ok() -> None:
    base = {"spec": {"id": "x-v1", "version": "1", "sha256": "0" * 64}}
    wrong = CertifyArtefact.model_validate(
        {**base, "obligations": [{"property_id": "p", "expect": "unsat", "answer": "sat"}]}
    )
    assert not wrong.ok and not wrong.for_property("p")[0].ok
    trusted = CertifyArtefact.model_validate(
        {**base, "obligations": [{"property_id": "p", "expect": "sat", "answer": "sat"}],
         "untrusted": ["p/main: a witness without a depth", "p-2: not a property of this spec"]}
    )  # fmt: skip
    assert not trusted.ok
    assert trusted.untrusted_for("p") == ["p/main: a witness without a depth"]
    assert not CertifyArtefact.model_validate(base).ok  # nothing re-checked is not ok
