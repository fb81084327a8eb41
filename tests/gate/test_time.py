"""The gate's time limits come from the spec (hole 8), and it can trust no file (hole 10).

Issue 11: the proof covers states at most the spec's ``time.max_state_age_s`` old, so a gate
must not accept older ones; ``reprove=True`` proves the spec at start-up; a gate given the
user's key refuses a certificate not signed with it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety import Gate
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.errors import CertificateError, GateConfigError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec, load_spec
from tests.conftest import SPEC_PATH, ready_state, triplet

NOW = 1000.0
KEY = b"a user's key, 32 bytes long ....."


def _gate(spec: Any, **kwargs: Any) -> Gate:
    kwargs.setdefault("allow_unverified", True)
    return Gate.from_spec(spec, clock=lambda: NOW, **kwargs)


# ---- hole 8: the staleness limit is the spec's -------------------------------------------------


def test_a_gate_without_a_limit_takes_the_specs(spec: Spec) -> None:
    assert spec.timing is not None and spec.timing.max_state_age_s == 3
    gate = _gate(spec)
    assert gate.max_state_age_s == 3.0
    # 4 s old: inside the old 5 s default, outside what the proof covers
    d = gate.check(ready_state(timestamp=NOW - 4.0), triplet("INSERT"))
    assert not d.allowed and [r.code for r in d.reasons] == ["stale"]
    fresh = _gate(spec).check(ready_state(timestamp=NOW - 3.0), triplet("INSERT"))
    assert fresh.allowed and fresh.function == "INSERT"


def test_the_future_limit_is_the_specs_clock_skew(spec: Spec) -> None:
    assert _gate(spec).check(ready_state(timestamp=NOW + 0.09), triplet("INSERT")).allowed
    d = _gate(spec).check(ready_state(timestamp=NOW + 0.15), triplet("INSERT"))
    assert not d.allowed and [r.code for r in d.reasons] == ["future"]


@pytest.mark.parametrize(
    ("kwargs", "what"),
    [({"max_state_age_s": 3.5}, "max_state_age_s"), ({"max_future_s": 0.5}, "max_clock_skew_s")],
)
def test_a_laxer_limit_than_the_specs_is_refused(spec: Spec, kwargs: Any, what: str) -> None:
    with pytest.raises(GateConfigError, match=f"laxer than the spec's time.{what}"):
        _gate(spec, **kwargs)


def test_a_gate_built_directly_is_held_to_the_spec_too(spec: Spec) -> None:
    with pytest.raises(GateConfigError, match=r"laxer than the spec's time\.max_state_age_s"):
        Gate(
            spec,
            certificate_sha256=None,
            audit=None,
            hooks=None,
            clock=lambda: NOW,
            max_state_age_s=5.0,
            max_future_s=0.0,
            max_proposal_chars=100,
        )


def test_a_stricter_limit_is_allowed(spec: Spec) -> None:
    gate = _gate(spec, max_state_age_s=1.0, max_future_s=0)
    assert gate.max_state_age_s == 1.0
    d = gate.check(ready_state(timestamp=NOW - 1.5), triplet("INSERT"))
    assert not d.allowed and [r.code for r in d.reasons] == ["stale"]


def test_the_limit_is_exact_where_the_float_age_rounds_to_it(spec: Spec) -> None:
    # 3.0 - (-1e-300) is 3 + 1e-300 exactly, which the float subtraction rounds to 3.0
    gate = Gate.from_spec(spec, allow_unverified=True, clock=lambda: 3.0)
    d = gate.check(ready_state(timestamp=-1e-300), triplet("INSERT"))
    assert not d.allowed and [r.code for r in d.reasons] == ["stale"]
    gate = Gate.from_spec(spec, allow_unverified=True, clock=lambda: 3.0)
    assert gate.check(ready_state(timestamp=0.0), triplet("INSERT")).allowed


def test_a_spec_without_a_time_section_keeps_the_defaults(spec_doc: Any) -> None:
    del spec_doc["time"]
    spec_doc.pop("shield", None)  # its continues rule needs the execution window
    for p in spec_doc["properties"]:
        p.pop("during_execution", None)
    gate = _gate(load_spec(spec_doc), max_state_age_s=60.0)
    assert gate.max_state_age_s == 60.0
    assert _gate(load_spec(spec_doc)).max_state_age_s == 5.0


# ---- hole 10: reprove and signed certificates at start-up -----------------------------------


def test_reprove_starts_a_verified_gate(spec: Spec) -> None:
    gate = Gate.from_spec(spec, reprove=True, clock=lambda: NOW)
    assert gate.verified and gate.certificate_sha256 is not None
    d = gate.check(ready_state(timestamp=NOW), triplet("INSERT"))
    assert d.allowed and d.certificate_sha256 == gate.certificate_sha256


def test_reprove_refuses_a_spec_with_a_refuted_property(mutate: Any) -> None:
    broken = mutate(
        lambda d: d["functions"]["INSERT"].update(
            requires=["active", "vision_ready", "range_initialized"]
        )
    )
    with pytest.raises(CertificateError) as info:
        Gate.from_spec(broken, reprove=True)
    message = str(info.value)
    assert "not every property is PROVED" in message
    assert "insert-only-when-truly-aligned: REFUTED" in message


def test_reprove_refuses_even_with_a_certificate(mutate: Any, tmp_path: Path) -> None:
    # the drift budget no longer fits: a stale certificate of it would not be believed
    def drift(d: dict[str, Any]) -> None:
        d["time"]["drift_per_s"]["true_err_x_um"] = 0.2

    broken = mutate(drift)
    honest = Certificate.from_report(prove(broken))
    with pytest.raises(CertificateError, match="REFUTED"):
        Gate.from_spec(broken, honest, reprove=True)


@pytest.fixture(scope="module")
def certificate(spec: Spec) -> Certificate:
    return Certificate.from_report(prove(spec))


def test_a_signed_certificate_starts_a_gate_with_the_key(
    spec: Spec, certificate: Certificate, tmp_path: Path
) -> None:
    path = tmp_path / "cert.json"
    signed = certificate.sign(KEY)
    signed.write(path)
    gate = Gate.from_spec(spec, path, certificate_key=KEY, clock=lambda: NOW)
    assert gate.verified and gate.certificate_sha256 == signed.content_sha256
    d = gate.check(ready_state(timestamp=NOW), triplet("INSERT"))
    assert (d.allowed, d.function, d.reasons) == (True, "INSERT", ())
    assert d.certificate_sha256 == signed.content_sha256


def _forged(cert: Certificate) -> Certificate:
    """A signed certificate edited and rehashed by someone without the key."""
    edited = cert.sign(KEY).model_copy(update={"tool_version": "forged"})
    return edited.model_copy(update={"content_sha256": edited.computed_hash()})


@pytest.mark.parametrize("which", ["unsigned", "forged", "other key"])
def test_a_gate_with_the_key_refuses_an_unsigned_or_forged_certificate(
    spec: Spec, certificate: Certificate, tmp_path: Path, which: str
) -> None:
    cert = {
        "unsigned": certificate,
        "forged": _forged(certificate),
        "other key": certificate.sign(b"somebody else's key, 32 bytes.."),
    }[which]
    path = tmp_path / "cert.json"
    cert.write(path)
    Gate.from_spec(spec, path, allow_unverified=False)  # without the key, the hash checks out
    match = "not signed" if which == "unsigned" else "signature does not match"
    with pytest.raises(CertificateError, match=match):
        Gate.from_spec(spec, path, certificate_key=KEY)
    with pytest.raises(CertificateError, match=match):
        Gate.from_spec(spec, cert, certificate_key=KEY)  # a Certificate object too


def test_a_key_without_a_certificate_is_a_config_error(spec: Spec) -> None:
    with pytest.raises(GateConfigError, match="certificate_key needs a certificate"):
        Gate.from_spec(spec, reprove=True, certificate_key=KEY)


def test_the_cli_refuses_a_forged_certificate_at_start_up(
    spec: Spec, certificate: Certificate, tmp_path: Path
) -> None:
    key_file = tmp_path / "user.key"
    key_file.write_bytes(KEY + b"\n")
    path = tmp_path / "cert.json"
    _forged(certificate).write(path)
    args = ["simulate", "--spec", spec.id, "--plant", "fake", "--trials", "1"]
    args += ["--certificate", str(path)]
    refused = CliRunner().invoke(app, [*args, "--certificate-key", str(key_file)])
    assert refused.exit_code == 1, refused.output
    assert "certificate refused: certificate signature does not match" in refused.output
    certificate.sign(KEY).write(path)
    ok = CliRunner().invoke(app, [*args, "--certificate-key", str(key_file), "-f", "json"])
    assert ok.exit_code == 0, ok.output


def test_the_cli_reprove_refuses_a_spec_that_drifts_too_far(tmp_path: Path) -> None:
    spec_file = tmp_path / "s.yaml"
    text = SPEC_PATH.read_text()
    spec_file.write_text(text.replace("    true_err_x_um: 0.1\n", "    true_err_x_um: 0.2\n", 1))
    args = ["simulate", "--plant", "fake", "--trials", "1", "--spec", str(spec_file)]
    refused = CliRunner().invoke(app, [*args, "--reprove"])
    assert refused.exit_code == 1, refused.output
    assert "is not proved (REFUTED); the gate refuses it" in refused.output
