"""Proof certificates: what was proved about which exact spec, by which solver.

A certificate names the spec (its :class:`~medvla_safety.spec.ref.SpecRef`: id, version,
sha256 of the canonical document), every verdict,
the solver and its version, the seed, the options and the time. The gate refuses to build
from a spec whose certificate does not match it or does not prove every property.

The certificate carries a sha256 of its own canonical content, which catches corruption and
careless edits; it is not a signature (anyone can recompute it), so keep certificates where
the spec is kept, under review.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from medvla_safety.canonical import canonical_sha256
from medvla_safety.errors import CertificateError
from medvla_safety.prove.results import ProofReport, Verdict
from medvla_safety.spec.ref import SpecRef

__all__ = ["CERTIFICATE_FORMAT", "Certificate", "CertifiedProperty", "check_certificate"]

CERTIFICATE_FORMAT = "medvla-safety-certificate/2"
"""Format 2 names the spec as one ``spec: {id, version, sha256}`` object."""


class CertifiedProperty(BaseModel):
    """One verdict in a certificate."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: str
    kind: str
    verdict: Literal["PROVED", "REFUTED", "UNKNOWN"]
    k: int | None = None
    seconds: float = 0.0
    core: list[str] = Field(default_factory=list)


class Certificate(BaseModel):
    """A proof certificate (JSON)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["medvla-safety-certificate/2"] = "medvla-safety-certificate/2"
    spec: SpecRef
    verdict: Literal["PROVED", "REFUTED", "UNKNOWN"]
    properties: list[CertifiedProperty]
    solver: str
    seed: int
    timeout_ms: int
    k_max: int
    bmc_depth: int
    seconds: float
    created: str
    tool_version: str
    content_sha256: str = Field("", description="sha256 of this certificate without this field")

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
            spec=report.spec,
            verdict=report.verdict.value,
            properties=[
                CertifiedProperty(
                    id=r.id,
                    kind=r.kind,
                    verdict=r.verdict.value,
                    k=r.k,
                    seconds=round(r.seconds, 6),
                    core=list(r.core),
                )
                for r in report.results
            ],
            solver=report.solver,
            seed=report.seed,
            timeout_ms=report.timeout_ms,
            k_max=report.k_max,
            bmc_depth=report.bmc_depth,
            seconds=round(report.seconds, 6),
            created=report.created,
            tool_version=report.tool_version,
        )
        return cert.model_copy(update={"content_sha256": cert.computed_hash()})

    def computed_hash(self) -> str:
        """sha256 of the canonical content, excluding ``content_sha256``."""
        return canonical_sha256(self.model_dump(mode="json", exclude={"content_sha256"}))

    def write(self, path: str | Path) -> None:
        """Write the certificate as JSON."""
        Path(path).write_text(self.model_dump_json(indent=2) + "\n", encoding="utf-8")

    @classmethod
    def read(cls, path: str | Path) -> Certificate:
        """Read and validate a certificate file.

        Raises:
            CertificateError: When it is missing, not JSON, malformed or altered.
        """
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise CertificateError(f"cannot read certificate {p}: {exc}") from None
        try:
            cert = cls.model_validate_json(text)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first.get("loc", ()))
            raise CertificateError(
                f"certificate {p} is malformed: {first.get('msg')} at {where or 'top level'}"
            ) from None
        if cert.content_sha256 != cert.computed_hash():
            raise CertificateError(
                f"certificate {p} was altered: its content hash does not match "
                f"(recorded {cert.content_sha256[:12]}…, computed {cert.computed_hash()[:12]}…)"
            )
        return cert


def check_certificate(cert: Certificate, spec: SpecRef, property_ids: list[str]) -> None:
    """Raise :class:`CertificateError` unless ``cert`` proves every property of this spec.

    Args:
        cert: The certificate.
        spec: The spec's identity (``spec.ref``).
        property_ids: The ids the spec declares; each must be PROVED in the certificate.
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
    missing = [pid for pid in property_ids if pid not in verdicts]
    if missing:
        raise CertificateError(f"certificate does not cover properties {missing}")
    failed = {pid: v for pid, v in verdicts.items() if v != Verdict.PROVED.value}
    if failed or cert.verdict != Verdict.PROVED.value:
        listing = ", ".join(f"{k}: {v}" for k, v in failed.items())
        raise CertificateError(f"certificate does not prove every property ({listing})")
