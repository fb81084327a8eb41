"""Proof certificates: what was proved about which exact spec, by which solver.

A certificate names the spec (its :class:`~medvla_safety.runtime.spec.ref.SpecRef`: id, version,
sha256 of the canonical document), every verdict,
the solver and its version, the seed, the options and the time. The gate refuses to build
from a spec whose certificate does not match it or does not prove every property.

The certificate carries a sha256 of its own canonical content, which catches corruption and
careless edits; it is not a signature (anyone can recompute it). A certificate can also be
signed: an HMAC-SHA256 of that content under a key the user holds (the audit log's key
format, at least 16 bytes; ``medvla-safety certify --sign`` signs only what cvc5 re-checked),
so a forgery that edits a verdict and recomputes the hash is refused by whoever checks with
the key.

Nothing in a certificate reaches a solver as text. The one expression a certificate carries,
an inductive invariant, is written in the spec's own expression language (the grammar of
:mod:`medvla_safety.runtime.expr.parse`): the reader parses it with that closed grammar (length and
nesting limits included) and the checker type-checks it against the spec's variables and
constants (:func:`invariant_expr`) before writing any SMT-LIB from the typed AST itself.
"""

from __future__ import annotations

import hmac
import json
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import ConfigDict, Field, ValidationError, field_validator

from medvla_safety.analysis.prove.part import MAX_UNROLLING, ProofPart, parse_invariant
from medvla_safety.analysis.prove.results import ProofReport, ProofRun, PropertyVerdict, Verdict
from medvla_safety.canonical import canonical_sha256
from medvla_safety.errors import CertificateError, SpecError
from medvla_safety.runtime.audit.log import MIN_KEY_BYTES
from medvla_safety.runtime.expr.check import Scope, check
from medvla_safety.runtime.expr.nodes import BOOL, Expr
from medvla_safety.runtime.expr.parse import Source
from medvla_safety.runtime.spec.ref import SpecRef

if TYPE_CHECKING:
    from medvla_safety.runtime.spec.compiled import Spec

__all__ = [
    "CERTIFICATE_FORMAT",
    "MAX_UNROLLING",
    "WELL_FORMEDNESS_CHECKS",
    "Certificate",
    "CertifiedProperty",
    "ProofPart",
    "check_certificate",
    "invariant_expr",
    "invariant_scope",
    "parse_invariant",
]

CERTIFICATE_FORMAT = "medvla-safety-certificate/3"
"""Format 3 writes invariants in the spec's expression language (format 2 wrote SMT-LIB text,
which is no longer read: prove the spec again)."""
_OLD_FORMATS = ("medvla-safety-certificate/1", "medvla-safety-certificate/2")

_MAC_CONTEXT = b"medvla-safety-certificate signature\n"

WELL_FORMEDNESS_CHECKS = (
    "wf:assumptions-consistent",
    "wf:init-satisfiable",
    "wf:effects-in-domain",
    "wf:steps-complete",
    "wf:reset-keeps-invariants",
    "wf:world-moved-keeps-invariants",
)
"""The built-in checks every certificate must prove: without them a property may be vacuous,
or hold on the model's steps but not after a reset or a step in which nothing executed."""


class CertifiedProperty(PropertyVerdict):
    """One verdict in a certificate: the :class:`PropertyVerdict` ``proof.json`` writes too.

    Its ``parts`` are the prover's own :class:`~medvla_safety.analysis.prove.part.ProofPart`
    records, which ``medvla-safety certify`` re-checks.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)


class Certificate(ProofRun):
    """A proof certificate (JSON): the run's record (:class:`ProofRun`), its verdicts, its hash."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["medvla-safety-certificate/3"] = "medvla-safety-certificate/3"
    verdict: Literal["PROVED", "REFUTED", "UNKNOWN"]
    properties: list[CertifiedProperty]
    content_sha256: str = Field("", description="sha256 of this certificate without this field")
    signature: str = Field(
        "", description="HMAC-SHA256 of the content under the user's key (empty: unsigned)"
    )

    @field_validator("spec")
    @classmethod
    def _hash_form(cls, v: SpecRef) -> SpecRef:
        if not re.fullmatch(r"[0-9a-f]{64}", v.sha256):
            raise ValueError("spec.sha256 must be 64 lower-case hex digits")
        return v

    @classmethod
    def from_report(cls, report: ProofReport) -> Certificate:
        """The certificate of a proof run."""
        cert = cls(
            **{**dict(report.run), "seconds": round(report.seconds, 6)},
            verdict=report.verdict.value,
            properties=[
                CertifiedProperty(
                    id=r.id,
                    kind=r.kind,
                    verdict=r.verdict.value,
                    k=r.k,
                    seconds=round(r.seconds, 6),
                    core=list(r.core),
                    parts=list(r.parts),
                )
                for r in report.results
            ],
        )
        return cert.model_copy(update={"content_sha256": cert.computed_hash()})

    def computed_hash(self) -> str:
        """sha256 of the canonical content, excluding ``content_sha256``."""
        body = self.model_dump(mode="json", exclude={"content_sha256", "signature"})
        for prop in body["properties"]:
            if not prop["parts"]:  # certificates written before proof parts keep their hash
                del prop["parts"]
        return canonical_sha256(body)

    def _mac(self, key: bytes) -> str:
        if not isinstance(key, bytes) or len(key) < MIN_KEY_BYTES:
            raise CertificateError(f"a signing key must be bytes, at least {MIN_KEY_BYTES} of them")
        return hmac.new(key, _MAC_CONTEXT + self.computed_hash().encode(), "sha256").hexdigest()

    def sign(self, key: bytes) -> Certificate:
        """This certificate signed with ``key`` (:func:`~medvla_safety.runtime.audit.read_key`)."""
        return self.model_copy(update={"signature": self._mac(key)})

    def check_signature(self, key: bytes) -> None:
        """Raise :class:`CertificateError` unless this certificate is signed with ``key``."""
        if not self.signature:
            raise CertificateError("certificate is not signed, and a signing key was given")
        if not hmac.compare_digest(self.signature, self._mac(key)):
            raise CertificateError(
                "certificate signature does not match: it was changed after signing, or "
                "signed with another key"
            )

    def write(self, path: str | Path) -> None:
        """Write the certificate as JSON."""
        Path(path).write_text(self.model_dump_json(indent=2) + "\n", encoding="utf-8")

    @classmethod
    def read(cls, path: str | Path, key: bytes | None = None) -> Certificate:
        """Read and validate a certificate file.

        Args:
            path: The file.
            key: When given, the certificate must be signed with this key.

        Raises:
            CertificateError: When it is missing, not JSON, malformed, altered, or (with a
                key) unsigned or signed otherwise.
        """
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise CertificateError(f"cannot read certificate {p}: {exc}") from None
        _refuse_old_format(text, p)
        try:
            cert = cls.model_validate_json(text)
        except ValidationError as exc:
            raise malformed(exc, f"certificate {p}") from None
        if cert.content_sha256 != cert.computed_hash():
            raise CertificateError(
                f"certificate {p} was altered: its content hash does not match "
                f"(recorded {cert.content_sha256[:12]}…, computed {cert.computed_hash()[:12]}…)"
            )
        if key is not None:
            cert.check_signature(key)
        return cert


def _refuse_old_format(text: str, path: Path) -> None:
    """A clear refusal of certificates in a format this version no longer reads."""
    try:
        doc: Any = json.loads(text)
    except ValueError:
        return  # the model's validation says what is wrong
    fmt = doc.get("format") if isinstance(doc, dict) else None
    if fmt in _OLD_FORMATS:
        raise CertificateError(
            f"certificate {path} is in format {fmt!r}, which wrote invariants as SMT-LIB text "
            f"and is no longer read; run 'medvla-safety prove SPEC --certificate FILE' again "
            f"to write {CERTIFICATE_FORMAT!r}"
        )


def _short(text: str) -> str:
    return repr(text if len(text) <= 60 else text[:57] + "...")


def invariant_scope(spec: Spec) -> Scope:
    """What an invariant may name: the spec's state variables (hidden ones too) and constants.

    No ``next()``, no ``enabled()``, no definitions: an invariant is a predicate of one state.
    """
    return Scope(
        variables={n: v.info for n, v in spec.variables.items()},
        constants=dict(spec.constants),
        context="an invariant",
    )


def invariant_expr(text: str, spec: Spec) -> Expr:
    """A certificate's invariant as a typed Boolean expression over ``spec``'s state.

    Raises:
        CertificateError: When it does not parse, or does not type-check against the spec
            (an unknown name, a type error, non-linear arithmetic, ``next``/``enabled``).
    """
    surface = parse_invariant(text)
    try:
        return check(surface, invariant_scope(spec), Source(text, line=1, column=1), BOOL)
    except SpecError as exc:
        raise CertificateError(
            f"invariant {_short(text)} is not a Boolean expression over {spec.id}'s state: "
            f"{exc.issues[0]}"
        ) from None


def check_certificate(cert: Certificate, spec: SpecRef, property_ids: list[str]) -> None:
    """Raise :class:`CertificateError` unless ``cert`` proves every property of this spec.

    Args:
        cert: The certificate.
        spec: The spec's identity (``spec.ref``).
        property_ids: The ids the spec declares; each must be PROVED in the certificate, and
            so must every built-in well-formedness check (:data:`WELL_FORMEDNESS_CHECKS`).
    """
    got = cert.spec
    if got.id != spec.id or got.version != spec.version:
        raise CertificateError(
            f"certificate is for {got.id} {got.version}, not {spec.id} {spec.version}"
        )
    if got.sha256 != spec.sha256:
        raise CertificateError(
            f"certificate was made for a different text of {spec.id} (sha256 "
            f"{got.sha256[:12]}… vs the spec's {spec.sha256[:12]}…); prove the spec again"
        )
    verdicts = {p.id: p.verdict for p in cert.properties}
    required = [*property_ids, *(w for w in WELL_FORMEDNESS_CHECKS if w not in property_ids)]
    missing = [pid for pid in required if pid not in verdicts]
    if missing:
        raise CertificateError(f"certificate does not cover properties {missing}")
    failed = {pid: v for pid, v in verdicts.items() if v != Verdict.PROVED.value}
    if failed or cert.verdict != Verdict.PROVED.value:
        listing = ", ".join(f"{k}: {v}" for k, v in failed.items())
        raise CertificateError(f"certificate does not prove every property ({listing})")


def malformed(exc: ValidationError, what: str = "certificate") -> CertificateError:
    """The error for a certificate that fails validation: its first problem and where."""
    first = exc.errors()[0]
    where = ".".join(str(x) for x in first.get("loc", ()))
    msg = str(first.get("msg")).removeprefix("Value error, ")
    return CertificateError(f"{what} is malformed: {msg} at {where or 'top level'}")
