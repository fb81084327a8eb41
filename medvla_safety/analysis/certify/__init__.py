"""Independent checking of proofs: every PROVED verdict re-checked by a second solver.

The prover (Z3) writes, with each verdict, how it was proved (k-induction at k with its unsat
core, an inductive invariant, a witness depth). This package reads the spec's documented
semantics itself, writes every proof obligation as SMT-LIB 2 text and has cvc5 re-check it.
It shares no code with the prover's encoding (``prove/encoding.py``, ``expr/to_z3.py``).

Example:
    >>> from medvla_safety.analysis.prove import prove
    >>> from medvla_safety.analysis.prove.certificate import Certificate
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> result = certify(Certificate.from_report(prove(spec)), spec)
    >>> result.ok
    True
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from medvla_safety.analysis.certify.check import Answer, cvc5_version, run_cvc5
from medvla_safety.analysis.certify.obligations import Obligation, Plan, plan
from medvla_safety.analysis.prove.certificate import WELL_FORMEDNESS_CHECKS, Certificate, malformed
from medvla_safety.errors import CertificateError
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["Answer", "CertifyResult", "Obligation", "Plan", "certify", "plan"]


@dataclass(frozen=True)
class CertifyResult:
    """What the second solver made of a certificate.

    Attributes:
        answers: cvc5's answer to each obligation.
        untrusted: PROVED parts the checker could not write as obligations (each one a
            reason): they would have to be trusted, so the certificate is not re-checked.
        solver: The second solver and its version.
        seconds: Wall time.
        not_proved: Verdicts of the certificate that are not PROVED, and the spec's properties
            and built-in ``wf:`` checks it does not cover (nothing to re-check, but the
            certificate does not prove the spec, and the gate refuses it).
    """

    answers: tuple[Answer, ...]
    untrusted: tuple[str, ...]
    solver: str
    seconds: float
    not_proved: tuple[str, ...] = ()

    @property
    def failed(self) -> tuple[Answer, ...]:
        """Obligations cvc5 did not discharge (a wrong answer, unknown, or an error)."""
        return tuple(a for a in self.answers if not a.ok)

    @property
    def ok(self) -> bool:
        """Every verdict PROVED, every obligation re-checked, none failed and none trusted."""
        return bool(self.answers) and not self.failed and not self.untrusted and not self.not_proved

    def summary(self) -> str:
        """``N/N obligations re-checked by cvc5, 0 trusted``."""
        good = len(self.answers) - len(self.failed)
        return (
            f"{good}/{len(self.answers)} obligations re-checked by {self.solver.split()[0]}, "
            f"{len(self.untrusted)} trusted"
        )


def _validated(cert: Certificate) -> Certificate:
    """``cert`` with every field validated again (an object may have been built unvalidated)."""
    try:
        return Certificate.model_validate(cert.model_dump(mode="json"))
    except ValidationError as exc:
        raise malformed(exc) from None


def certify(
    cert: Certificate | str | Path,
    spec: Spec,
    *,
    timeout_ms: int = 10_000,
    progress: Callable[[int, int], None] | None = None,
) -> CertifyResult:
    """Re-check every PROVED verdict of ``cert`` about ``spec`` with cvc5.

    Args:
        cert: A certificate, or the path of one (its content hash is checked).
        spec: The spec it is for.
        timeout_ms: Limit per obligation.
        progress: Called as ``progress(done, total)``.

    Raises:
        CertificateError: When the certificate is malformed (an invariant that does not parse
            or type-check against ``spec`` included), altered or for another spec.
    """
    start = time.perf_counter()
    cert = Certificate.read(cert) if not isinstance(cert, Certificate) else _validated(cert)
    got, want = cert.spec, spec.ref
    if (got.id, got.version, got.sha256) != (want.id, want.version, want.sha256):
        raise CertificateError(
            f"certificate is for {got.id} {got.version} (sha256 {got.sha256[:12]}…), "
            f"not {want.id} {want.version} ({want.sha256[:12]}…)"
        )
    p = plan(spec, cert)
    answers = []
    for i, ob in enumerate(p.obligations):
        if progress:
            progress(i, len(p.obligations))
        answers.append(run_cvc5(ob, timeout_ms))
    not_proved = tuple(f"{c.id}: {c.verdict}" for c in cert.properties if c.verdict != "PROVED")
    covered = {c.id for c in cert.properties}
    required = [p.id for p in spec.properties] + list(WELL_FORMEDNESS_CHECKS)
    not_proved += tuple(
        f"{pid}: not in the certificate (prove the spec again)"
        for pid in dict.fromkeys(required)
        if pid not in covered
    )
    return CertifyResult(
        tuple(answers), p.untrusted, cvc5_version(), time.perf_counter() - start, not_proved
    )
