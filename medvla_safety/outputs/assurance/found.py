"""The evidence folder as the assurance case reads it: once, and nothing at its word.

``certificate.json`` is read as the gate reads it (content hash, format, invariants parsed by
the spec language's grammar, signature when a key is given), must name this spec text, and is
re-checked now with cvc5; the traceability rows, the certificate section and the junit report
are read beside it. :class:`Found` holds it all for the leaves (``leaves.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.errors import MedVLAError
from medvla_safety.outputs.assurance.junit import JunitReport, read_junit
from medvla_safety.outputs.assurance.model import Evidence, EvidenceKind, EvidenceState
from medvla_safety.outputs.evidence.inputs import PARTS, ReportInputs
from medvla_safety.outputs.evidence.readers import certificate_section
from medvla_safety.outputs.evidence.traceability import traceability
from medvla_safety.runtime.spec.compiled import Spec

if TYPE_CHECKING:
    from medvla_safety.analysis.certify import CertifyResult

__all__ = ["JUNIT", "Checked", "Found", "Make", "read_evidence", "verify"]

JUNIT = ("junit.xml", "pytest --junitxml=junit.xml, or pass a report with --junit")
"""Where the test outcomes are looked for in the evidence folder, and what makes them."""


@dataclass(frozen=True)
class Checked:
    """``certificate.json`` as verified here, and its re-check by cvc5 now.

    Attributes:
        cert: The certificate, when it verifies (intact, readable, for this spec text, signed
            with the key when one is given).
        problem: Why it does not verify (the state and reason a leaf shows), else None.
        recheck: cvc5's answers now (None when the certificate does not verify or cvc5
            cannot run).
        recheck_problem: Why there is no re-check.
    """

    cert: Certificate | None
    problem: tuple[EvidenceState, str] | None
    recheck: CertifyResult | None = None
    recheck_problem: str = ""

    def live_problem(self, pid: str) -> str | None:
        """Why the re-check now does not vouch for ``pid`` (None when it does)."""
        if self.recheck is None:
            return f"certificate.json not re-checked now: {self.recheck_problem}"
        trusted = [u for u in self.recheck.untrusted if u.startswith((f"{pid}/", f"{pid}: "))]
        if trusted:
            return "re-checked now, but trusted, not re-checked: " + "; ".join(trusted)
        mine = [a for a in self.recheck.answers if a.obligation.property_id == pid]
        if not mine:
            return f"re-checked now: certificate.json has no obligation for {pid}"
        bad = [a for a in mine if not a.ok]
        if bad:
            return "re-checked now, cvc5 does not confirm it: " + "; ".join(
                f"{a.obligation.id}: expected {a.obligation.expect}, cvc5 said {a.answer}"
                for a in bad
            )
        return None

    def live_count(self, pid: str) -> int:
        """How many obligations of ``pid`` the re-check now discharged."""
        if self.recheck is None:
            return 0
        return sum(1 for a in self.recheck.answers if a.obligation.property_id == pid and a.ok)


_RECHECKS: dict[tuple[str, str], CertifyResult] = {}
"""Re-checks made in this process, by (spec sha256, certificate content): the same inputs give
the same obligations, so a case built twice from one folder re-checks it once."""


def _rechecked(cert: Certificate, spec: Spec) -> CertifyResult:
    from medvla_safety.analysis.certify import certify

    key = (spec.sha256, cert.computed_hash())
    if key not in _RECHECKS:
        if len(_RECHECKS) >= 16:
            _RECHECKS.clear()
        _RECHECKS[key] = certify(cert, spec)
    return _RECHECKS[key]


def verify(spec: Spec, inputs: ReportInputs, key: bytes | None) -> Checked:
    """Read ``certificate.json`` as the gate would, and re-check it with cvc5 now."""
    part = inputs.part("certificate")
    if part.status == "missing":
        return Checked(None, ("missing", f"{part.path} not found: not run"))
    try:
        cert = Certificate.read(inputs.root / part.path, key=key)
    except MedVLAError as exc:
        return Checked(None, ("failed", f"{part.path} does not verify: {exc}"))
    got, want = cert.spec, spec.ref
    if (got.id, got.version, got.sha256) != (want.id, want.version, want.sha256):
        return Checked(None, ("stale", f"{part.path} certifies another spec text"))
    try:
        return Checked(cert, None, _rechecked(cert, spec))
    except MedVLAError as exc:  # a malformed invariant, or no cvc5 here
        return Checked(cert, ("failed", f"{part.path} does not re-check: {exc}"), None, str(exc))


@dataclass(frozen=True)
class Found:
    """The evidence folder as read once: parts, traceability rows, certificate, junit."""

    spec: Spec
    inputs: ReportInputs
    rows: Mapping[str, Mapping[str, Any]]
    certificate: Mapping[str, Any]
    junit: JunitReport | None
    junit_problem: str
    junit_source: str
    checked: Checked

    def source(self, part: str) -> tuple[str, str]:
        """(path relative to the evidence folder, sha256 of the file) of one part."""
        path = self.inputs.part(part).path
        file = self.inputs.file(path)
        return path, file.sha256 if file else ""

    def absent(self, kind: EvidenceKind, part: str) -> Evidence:
        """The evidence of a part that is missing or unreadable."""
        p = self.inputs.part(part)
        return Evidence(
            kind=kind,
            state="missing" if p.status == "missing" else "failed",
            reason=f"{p.path} not found: not run" if p.status == "missing" else str(p.error),
            source=p.path,
            command=p.command,
        )


class Make:
    """Evidence of one kind from one part of the folder, about the spec the part names."""

    def __init__(self, found: Found, kind: EvidenceKind, part: str, sha: str) -> None:
        self.kind, self.part, self.sha = kind, part, sha
        self.source, self.sha256 = found.source(part)

    def __call__(self, state: EvidenceState, text: str, **fields: Any) -> Evidence:
        """``ok`` evidence with ``text`` as its summary, or evidence that does not count, why."""
        return Evidence(
            kind=self.kind,
            state=state,
            **{"summary" if state == "ok" else "reason": text},
            **{
                "source": self.source,
                "sha256": self.sha256,
                "spec_sha256": self.sha,
                "command": PARTS[self.part][1],
                **fields,
            },
        )


def read_evidence(
    spec: Spec,
    inputs: ReportInputs,
    tests_dir: Path | None,
    junit: Path | None,
    key: bytes | None = None,
) -> Found:
    """The evidence folder read once: traceability rows, certificate, junit."""
    trace = traceability(
        spec,
        inputs.data("proof"),
        inputs.data("certificate"),
        inputs.data("mutation"),
        inputs.data("fuzz"),
        tests_dir,
    )
    rows: dict[str, Mapping[str, Any]] = {}
    for h in trace["hazards"]:
        rows.update({p["id"]: p for p in h["properties"]})
    rows.update({p["id"]: p for p in trace["untraced"]})
    path = junit if junit is not None else inputs.root / JUNIT[0]
    report, problem = None, ""
    if junit is not None or path.is_file():
        report = read_junit(path)
    else:
        problem = f"not run: no {JUNIT[0]} in the evidence ({JUNIT[1]})"
    source = JUNIT[0] if junit is None else path.name
    return Found(
        spec,
        inputs,
        rows,
        certificate_section(inputs, spec.sha256),
        report,
        problem,
        source,
        verify(spec, inputs, key),
    )
