"""The ``certify.json`` artefact: what cvc5 made of each obligation of one certificate.

``medvla-safety certify CERT --out certify.json`` writes it; the assurance case reads it (each
property's re-check is a solution of the argument). It names the spec and the content hash of
the certificate it re-checked, so a re-check of another certificate or spec text is stale.

Example:
    >>> art = CertifyArtefact.model_validate(
    ...     {"spec": {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64},
    ...      "certificate_sha256": "1" * 64,
    ...      "obligations": [{"id": "p/base/0", "property_id": "p", "expect": "unsat",
    ...                       "answer": "unsat"}]})
    >>> art.ok, art.for_property("p")[0].ok
    (True, True)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import Field

from medvla_safety.artefact import Artefact
from medvla_safety.runtime.spec.ref import SpecRef

if TYPE_CHECKING:
    from medvla_safety.analysis.certify import CertifyResult
    from medvla_safety.analysis.prove.certificate import Certificate

__all__ = ["CertifyArtefact", "ObligationEntry"]


class ObligationEntry(Artefact):
    """One obligation and cvc5's answer (``obligations[i]`` in ``certify.json``)."""

    id: str = ""
    property_id: str = ""
    part: str = ""
    role: str = ""
    expect: str = ""
    answer: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """cvc5 gave the answer that discharges the obligation."""
        return bool(self.expect) and self.answer == self.expect


class CertifyArtefact(Artefact):
    """A cvc5 re-check of one certificate, as written to ``certify.json``."""

    spec: SpecRef
    certificate_sha256: str = ""
    solver: str = ""
    seconds: float = 0.0
    created: str = ""
    tool_version: str = ""
    obligations: list[ObligationEntry] = Field(default_factory=list)
    untrusted: list[str] = Field(default_factory=list)
    not_proved: list[str] = Field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every obligation discharged, none trusted, every verdict PROVED (as CertifyResult.ok)."""
        return (
            bool(self.obligations)
            and all(o.ok for o in self.obligations)
            and not self.untrusted
            and not self.not_proved
        )

    def for_property(self, property_id: str) -> list[ObligationEntry]:
        """The obligations of one property (or well-formedness check), in order."""
        return [o for o in self.obligations if o.property_id == property_id]

    def untrusted_for(self, property_id: str) -> list[str]:
        """The parts of one property that could not be written out (and so were trusted)."""
        return [u for u in self.untrusted if u.startswith((f"{property_id}/", f"{property_id}: "))]

    @classmethod
    def from_result(cls, result: CertifyResult, certificate: Certificate) -> CertifyArtefact:
        """The artefact of a re-check of ``certificate``."""
        from datetime import UTC, datetime

        import medvla_safety

        return cls(
            spec=certificate.spec,
            certificate_sha256=certificate.content_sha256,
            solver=result.solver,
            seconds=result.seconds,
            created=datetime.now(UTC).isoformat(timespec="seconds"),
            tool_version=medvla_safety.__version__,
            obligations=[
                ObligationEntry(
                    id=a.obligation.id,
                    property_id=a.obligation.property_id,
                    part=a.obligation.part,
                    role=a.obligation.role,
                    expect=a.obligation.expect,
                    answer=a.answer,
                    seconds=a.seconds,
                )
                for a in result.answers
            ],
            untrusted=list(result.untrusted),
            not_proved=list(result.not_proved),
        )
