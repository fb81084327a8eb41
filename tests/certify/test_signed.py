"""Certificates name every well-formedness check, and can be signed (issue 11, hole 10)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety import Gate
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.errors import CertificateError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec

KEY = b"a key the user holds, 32 bytes.."


@pytest.fixture(scope="module")
def cert(spec: Spec) -> Certificate:
    return Certificate.from_report(prove(spec))


def rehash(c: Certificate) -> Certificate:
    return c.model_copy(update={"content_sha256": c.computed_hash()})


def test_a_certificate_without_its_wellformedness_checks_is_refused(
    spec: Spec, cert: Certificate, tmp_path: Path
) -> None:
    # without wf:init-satisfiable every property might hold vacuously
    props = [p for p in cert.properties if p.id != "wf:init-satisfiable"]
    path = tmp_path / "cert.json"
    rehash(cert.model_copy(update={"properties": props})).write(path)
    with pytest.raises(CertificateError, match="wf:init-satisfiable"):
        Gate.from_spec(spec, path)


def test_signed_certificates_refuse_a_rehashed_forgery(cert: Certificate, tmp_path: Path) -> None:
    signed = cert.sign(KEY)
    assert signed.signature and signed.content_sha256 == cert.content_sha256
    path = tmp_path / "cert.json"
    signed.write(path)
    Certificate.read(path, key=KEY)  # intact and signed with this key
    with pytest.raises(CertificateError, match="signature"):
        Certificate.read(path, key=b"another key of at least 16 bytes")
    with pytest.raises(CertificateError, match="not signed"):
        cert.write(path)
        Certificate.read(path, key=KEY)
    # a forger edits a verdict and recomputes the content hash: intact, but not signed by KEY
    props = [
        p.model_copy(update={"verdict": "PROVED", "parts": []}) if p.id == "estop-latch" else p
        for p in signed.properties
    ]
    rehash(signed.model_copy(update={"properties": props, "k_max": 9})).write(path)
    Certificate.read(path)  # the content hash alone cannot tell
    with pytest.raises(CertificateError, match="signature does not match"):
        Certificate.read(path, key=KEY)
    with pytest.raises(CertificateError, match="at least 16 of them"):
        cert.sign(b"short")


def test_certify_signs_only_what_it_rechecked(cert: Certificate, tmp_path: Path) -> None:
    runner = CliRunner()
    key = tmp_path / "key"
    key.write_bytes(KEY + b"\n")
    path = tmp_path / "cert.json"
    cert.write(path)
    r = runner.invoke(app, ["certify", str(path), "--key-file", str(key)])
    assert r.exit_code != 0 and "not signed" in str(r.exception)
    r = runner.invoke(app, ["certify", str(path), "--sign", "--key-file", str(key)])
    assert r.exit_code == 0, r.output
    assert "signed" in r.stdout
    Certificate.read(path, key=KEY)
    r = runner.invoke(app, ["certify", str(path), "--key-file", str(key)])
    assert r.exit_code == 0, r.output
    # a certificate that does not re-check is never signed
    forged = rehash(
        cert.model_copy(
            update={
                "properties": [
                    p.model_copy(update={"parts": []}) if p.id == "estop-latch" else p
                    for p in cert.properties
                ]
            }
        )
    )
    forged.write(path)
    r = runner.invoke(app, ["certify", str(path), "--sign", "--key-file", str(key)])
    assert r.exit_code == 1
    assert Certificate.read(path).signature == ""
