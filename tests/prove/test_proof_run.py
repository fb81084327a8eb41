"""One proof run, one record: the report, ``proof.json`` and the certificate share its ProofRun."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import ValidationError

from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.artefact import ProofArtefact
from medvla_safety.analysis.prove.certificate import Certificate, check_certificate
from medvla_safety.analysis.prove.part import MAX_UNROLLING, ProofPart
from medvla_safety.analysis.prove.results import ProofRun, PropertyVerdict
from medvla_safety.errors import CertificateError
from medvla_safety.runtime.spec import load_spec

SPECS = Path(__file__).parent.parent / "specs"
#: A certificate written by the code before ProofRun (ca84fed), kept byte for byte.
OLD = Path(__file__).parent / "fixtures" / "drug-injection-certificate-3.json"


def test_the_artefact_and_the_certificate_derive_the_reports_run() -> None:
    report = prove(load_spec(SPECS / "drug_injection.yaml"), recheck=False)
    run = report.run.model_copy(update={"seconds": round(report.seconds, 6)})
    art = ProofArtefact.model_validate(report.to_json())
    cert = Certificate.from_report(report)
    assert type(art.run()) is type(cert.run()) is ProofRun
    assert art.run() == cert.run() == run
    assert (cert.spec, cert.solver, cert.seed) == (report.spec, report.solver, report.seed)
    fields = set(PropertyVerdict.model_fields)  # each verdict: one record in both files
    assert isinstance(cert.properties[0], PropertyVerdict)
    assert isinstance(art.results[0], PropertyVerdict)
    assert [c.model_dump(include=fields) for c in cert.properties] == [
        r.model_dump(include=fields) for r in art.results
    ]


def test_a_certificate_written_before_the_one_record_still_reads_the_same(tmp_path: Path) -> None:
    spec = load_spec(SPECS / "drug_injection.yaml")
    old = Certificate.read(OLD)  # format /3, its content hash unchanged
    # it reads, but it predates the world-moved check (issue 22), so it no longer proves the
    # spec for a gate: a step in which nothing executes was not covered
    with pytest.raises(CertificateError, match=r"does not cover .*wf:world-moved-keeps-inv"):
        check_certificate(old, spec.ref, [p.id for p in spec.properties])
    again = tmp_path / "again.json"
    old.write(again)
    assert json.loads(again.read_text()) == json.loads(OLD.read_text())  # the same document
    assert Certificate.read(again).computed_hash() == old.content_sha256


def test_a_certificate_missing_a_run_field_is_refused(tmp_path: Path) -> None:
    doc = json.loads(OLD.read_text())
    del doc["seed"]
    (tmp_path / "c.json").write_text(json.dumps(doc))
    with pytest.raises(CertificateError, match="is malformed: Field required at seed"):
        Certificate.read(tmp_path / "c.json")


def test_a_part_is_one_record_in_the_report_proof_json_and_the_certificate() -> None:
    report = prove(load_spec(SPECS / "drug_injection.yaml"), recheck=False)
    art = ProofArtefact.model_validate_json(json.dumps(report.to_json()))
    cert = Certificate.model_validate_json(Certificate.from_report(report).model_dump_json())
    proved = [r for r in report.results if r.parts]
    assert proved, "the drug-injection proof has parts"
    for r in proved:
        read = next(a.parts for a in art.results if a.id == r.id)
        certified = next(p.parts for p in cert.properties if p.id == r.id)
        assert all(type(p) is ProofPart for p in (*r.parts, *read, *certified))
        assert list(r.parts) == read == certified, r.id


def test_a_proof_json_written_before_it_carried_parts_still_reads() -> None:
    doc = prove(load_spec(SPECS / "drug_injection.yaml"), recheck=False).to_json()
    for entry in doc["results"]:
        del entry["parts"]
    art = ProofArtefact.model_validate(doc)
    assert art.counts["PROVED"] == len(doc["results"])
    assert all(r.parts == [] for r in art.results)


def test_proof_json_refuses_a_part_the_certificate_would_refuse() -> None:
    doc = prove(load_spec(SPECS / "drug_injection.yaml"), recheck=False).to_json()
    entry = next(e for e in doc["results"] if e["parts"])
    entry["parts"][0]["k"] = MAX_UNROLLING + 1
    with pytest.raises(ValidationError, match="less than or equal to 1000"):
        ProofArtefact.model_validate(doc)
