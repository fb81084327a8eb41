"""The second solver's say in a proof run: cvc5 re-checks every PROVED verdict before it stands.

The re-check is the ``certify`` step (``medvla_safety/analysis/certify/``: obligations written from
the
spec's AST by a writer that shares no code with the Z3 encoding) run on the certificate of
this very run. A PROVED verdict that cvc5 does not confirm (an obligation answered ``sat``
where ``unsat`` discharges it, ``unknown``, or an error) is not PROVED: it becomes UNKNOWN,
with a message naming the obligation, and so does every PROVED verdict that relies on it as
a lemma, directly or through others. ``prove`` then fails (exit code 2) instead of leaving the
disagreement for a later ``certify`` run to find.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from medvla_safety.analysis.prove.results import ProofReport, PropertyResult, Verdict
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["Recheck", "cvc5_available", "recheck"]


@dataclass(frozen=True)
class Recheck:
    """What the cvc5 re-check of one proof run found.

    Attributes:
        obligations: Obligations cvc5 answered.
        confirmed: Of those, the ones answered as expected.
        trusted: PROVED parts the checker could not write as obligations (not re-checked).
        disagreements: ``property: why`` for each PROVED verdict the re-check did not confirm
            (its own obligation failed, or a lemma it relies on was not confirmed).
        seconds: Wall time of the re-check.
        skipped: Why there was no re-check (None: there was one).
    """

    obligations: int = 0
    confirmed: int = 0
    trusted: tuple[str, ...] = ()
    disagreements: tuple[str, ...] = ()
    seconds: float = 0.0
    skipped: str | None = None

    @property
    def agrees(self) -> bool:
        """cvc5 confirmed every obligation it was given."""
        return not self.disagreements

    def summary(self) -> str:
        """One line for people."""
        if self.skipped is not None:
            return f"not re-checked by cvc5: {self.skipped}"
        line = (
            f"{self.confirmed}/{self.obligations} obligations re-checked by cvc5, "
            f"{len(self.trusted)} trusted, in {self.seconds:.2f} s"
        )
        if self.disagreements:
            line += f"; cvc5 DISAGREES with Z3 on {len(self.disagreements)} verdict(s)"
        return line


def cvc5_available() -> bool:
    """cvc5 (``pip install 'medvla-safety[certify]'``) can be imported."""
    try:
        import cvc5  # noqa: F401
    except ImportError:
        return False
    return True


def recheck(report: ProofReport, spec: Spec, timeout_ms: int) -> ProofReport:
    """``report`` with every PROVED verdict cvc5 does not confirm turned into UNKNOWN.

    Args:
        report: A proof run of ``spec``.
        spec: The spec proved.
        timeout_ms: cvc5's limit per obligation.

    Returns:
        The report, its ``recheck`` field set; PROVED verdicts the re-check did not confirm
        (and those relying on them as lemmas) are UNKNOWN, saying why.

    Raises:
        MedVLAError: cvc5 is not installed.
    """
    from medvla_safety.analysis.certify import certify
    from medvla_safety.analysis.prove.certificate import Certificate

    result = certify(Certificate.from_report(report), spec, timeout_ms=timeout_ms)
    why: dict[str, str] = {}
    for a in result.failed:
        pid = a.obligation.property_id
        if pid not in why:
            why[pid] = (
                f"Z3 proved it, but the cvc5 re-check of obligation {a.obligation.id} "
                f"answered {a.answer} (expected {a.obligation.expect})"
            )
    results = list(report.results)
    changed = True
    while changed:  # a verdict resting on an unconfirmed lemma is unconfirmed too
        changed = False
        for r in results:
            if r.verdict is not Verdict.PROVED or r.id in why:
                continue
            shaky = sorted(c[len("lemma:") :] for c in _lemmas(r) if c[len("lemma:") :] in why)
            if shaky:
                why[r.id] = f"relies on lemma {shaky[0]}, which the cvc5 re-check did not confirm"
                changed = True
    results = [_unconfirmed(r, why[r.id]) if r.id in why else r for r in results]
    found = Recheck(
        obligations=len(result.answers),
        confirmed=sum(a.ok for a in result.answers),
        trusted=tuple(result.untrusted),
        disagreements=tuple(f"{pid}: {text}" for pid, text in why.items()),
        seconds=result.seconds,
    )
    return replace(report, results=tuple(results), recheck=found)


def _lemmas(r: PropertyResult) -> set[str]:
    names = {c for c in r.core if c.startswith("lemma:")}
    return names | {c for h in r.parts for c in h.core if c.startswith("lemma:")}


def _unconfirmed(r: PropertyResult, why: str) -> PropertyResult:
    return replace(
        r,
        verdict=Verdict.UNKNOWN,
        message=f"not confirmed: {why}",
        reason_unknown=why,
        parts=(),
    )
