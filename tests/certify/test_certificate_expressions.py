"""Certificates hold expressions in the spec's own language, parsed and typed before use.

Nothing read from a certificate reaches cvc5 as text: the checker parses the invariant with
the spec language's closed grammar, type-checks it against the spec's variables and writes
the SMT-LIB itself.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety import Gate
from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate, ProofPart
from medvla_safety.errors import CertificateError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec, load_spec
from tests.conftest import SPEC_PATH

KEY = b"a key the user holds, 32 bytes.."
PID = "insert-only-when-truly-aligned"
SPLICE = "true) (assert false) (define-fun |pad| () Bool true"


@pytest.fixture(scope="module")
def widened(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Spec, Certificate]:
    """The shipped spec with the align window widened to 8.5 µm, which prove refutes."""
    text = SPEC_PATH.read_text(encoding="utf-8")
    old = "  align_window_x_um:\n    value: 7.5\n"
    assert old in text
    path = tmp_path_factory.mktemp("widened") / "spec.yaml"
    path.write_text(text.replace(old, "  align_window_x_um:\n    value: 8.5\n"), encoding="utf-8")
    spec = load_spec(path)
    report = prove(spec)
    assert report.result(PID).verdict.value == "REFUTED"
    return path, spec, Certificate.from_report(report)


def forge(cert: Certificate, invariant: str, pid: str = PID) -> Certificate:
    """A forger's certificate: ``pid`` PROVED by ``invariant``, the content hash recomputed."""
    # model_construct: a forger writes whatever JSON they like, no validator runs here
    part = ProofPart.model_construct(name="main", method="invariant", invariant=invariant, core=[])
    props = [
        p.model_copy(update={"verdict": "PROVED", "k": None, "parts": [part]}) if p.id == pid else p
        for p in cert.properties
    ]
    forged = cert.model_copy(update={"properties": props, "verdict": "PROVED"})
    return forged.model_copy(update={"content_sha256": forged.computed_hash()})


def forged_file(cert: Certificate, invariant: str, path: Path) -> Path:
    """Write the forgery as JSON, as a forger would hand it over."""
    forge(cert, invariant).write(path)
    return path


def test_an_invariant_that_splices_smtlib_is_refused_never_signed_and_never_gated(
    widened: tuple[Path, Spec, Certificate], tmp_path: Path
) -> None:
    spec_path, spec, honest = widened
    path = forged_file(honest, SPLICE, tmp_path / "cert.json")
    key = tmp_path / "key"
    key.write_bytes(KEY + b"\n")
    r = CliRunner().invoke(
        app, ["certify", str(path), "--spec", str(spec_path), "--sign", "--key-file", str(key)]
    )
    assert r.exit_code != 0
    assert "re-checked by cvc5, 0 trusted" not in r.stdout
    assert "signed" not in r.stdout
    assert "invariant" in (r.stderr + str(r.exception))
    assert json.loads(path.read_text())["signature"] == ""
    # the gate started with the key: no gate, so INSERT at a measured 8.4 µm is never allowed
    gate = None
    with pytest.raises(CertificateError):
        gate = Gate.from_spec(spec, path, certificate_key=KEY)
    assert gate is None


def test_the_certificate_reader_refuses_the_splice(
    widened: tuple[Path, Spec, Certificate], tmp_path: Path
) -> None:
    _, spec, honest = widened
    path = forged_file(honest, SPLICE, tmp_path / "cert.json")
    with pytest.raises(CertificateError, match="invariant"):
        Certificate.read(path)
    with pytest.raises(CertificateError, match="invariant"):
        Gate.from_spec(spec, path)  # without a key, the reader refuses it too


@pytest.mark.parametrize(
    ("invariant", "why"),
    [
        (SPLICE, "unexpected character"),
        ("(<= |err_x_um| 10.0)", "unexpected character"),
        ("err_x_um and camera_ok", "must be bool"),
        ("no_such_variable <= 3", "unknown name"),
        ("phase == 'nowhere'", "not a member"),
        ("next(err_x_um) <= 3", "next()"),
        ("enabled(INSERT)", "enabled()"),
        ("err_x_um * err_y_um <= 3", "linear"),
        (" and ".join(["camera_ok"] * 1000), "longer than"),
        ("not " * 100 + "camera_ok", "deeper than"),
        ("", "empty"),
    ],
)
def test_a_malformed_or_untypable_invariant_rejects_the_certificate(
    widened: tuple[Path, Spec, Certificate], invariant: str, why: str
) -> None:
    _, spec, honest = widened
    with pytest.raises(CertificateError, match="invariant") as err:
        certify(forge(honest, invariant), spec)
    assert why in str(err.value)


def test_a_typable_but_wrong_invariant_is_caught_by_cvc5(
    widened: tuple[Path, Spec, Certificate],
) -> None:
    _, spec, honest = widened
    result = certify(forge(honest, "true"), spec)
    assert not result.ok
    # the invariant does not imply the property, and the reset and world-moved checks, which
    # take the forged verdict as a lemma, fail with it (the widened window is not safe after a
    # reset, nor after a step in which nothing executed, nor inductive over the model's steps)
    assert [a.obligation.id for a in result.failed] == [
        f"{PID}/main/property",
        "wf:reset-keeps-invariants/main/after reset",
        "wf:reset-keeps-invariants/main/steps keep them",
        "wf:world-moved-keeps-invariants/main/nothing executed",
        "wf:world-moved-keeps-invariants/main/steps keep them",
    ]


def test_a_certificate_of_the_old_format_is_refused_with_what_to_do(
    widened: tuple[Path, Spec, Certificate], tmp_path: Path
) -> None:
    _, _, honest = widened
    doc = json.loads(honest.model_dump_json())
    assert doc["format"] == "medvla-safety-certificate/3"
    doc["format"] = "medvla-safety-certificate/2"
    path = tmp_path / "old.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(CertificateError, match="SMT-LIB text and is no longer read") as err:
        Certificate.read(path)
    assert "prove SPEC --certificate FILE' again" in str(err.value)


@pytest.mark.parametrize(
    ("field", "value", "why"),
    [
        ("k", 10**9, "less than or equal to 1000"),
        ("depth", -1, "greater than or equal to 0"),
        ("core", ["guard:INSERT.x)\n(assert false"], "not a spec part's name"),
        ("name", "main|", "should match pattern"),
    ],
)
def test_every_field_that_shapes_an_obligation_is_bounded(
    widened: tuple[Path, Spec, Certificate], tmp_path: Path, field: str, value: object, why: str
) -> None:
    _, _, honest = widened
    doc = json.loads(honest.model_dump_json())
    prop = next(p for p in doc["properties"] if p["parts"])
    prop["parts"][0][field] = value
    path = tmp_path / "cert.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(CertificateError, match="malformed") as err:
        Certificate.read(path)
    assert why in str(err.value)


def test_a_certificate_object_built_unvalidated_is_validated_by_certify(
    widened: tuple[Path, Spec, Certificate],
) -> None:
    _, spec, honest = widened
    prop = next(p for p in honest.properties if p.parts and p.parts[0].method == "k-induction")
    parts = [prop.parts[0].model_copy(update={"k": 10**9})]  # model_copy runs no validator
    props = [p.model_copy(update={"parts": parts}) if p is prop else p for p in honest.properties]
    forged = honest.model_copy(update={"properties": props})
    with pytest.raises(CertificateError, match=r"malformed: .* less than or equal to 1000"):
        certify(forged, spec)
