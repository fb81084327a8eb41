"""One exception tree for mistakes; outcomes (rejections, verdicts) are values.

Every error carries structured fields and a message that says what happened, what was
expected and, where possible, how to fix it.

Example:
    >>> from medvla_safety.errors import SpecError, SpecIssue
    >>> err = SpecError([SpecIssue("unknown variable 'camra_ok'", file="s.yaml", line=3,
    ...                  column=14, hint="did you mean 'camera_ok'?")])
    >>> print(err)
    s.yaml:3:14: unknown variable 'camra_ok' (did you mean 'camera_ok'?)
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

__all__ = [
    "AuditError",
    "CertificateError",
    "ConformError",
    "GateConfigError",
    "MedVLAError",
    "MissingDependencyError",
    "SpecError",
    "SpecIssue",
    "closest",
    "did_you_mean",
]


class MedVLAError(Exception):
    """Base class of every error this package raises on purpose."""


@dataclass(frozen=True)
class SpecIssue:
    """One problem found in a spec, located as precisely as the source allows.

    Attributes:
        message: What is wrong, in one sentence.
        file: The spec file, when the spec came from a file.
        line: 1-based line in ``file``.
        column: 1-based column in ``file``.
        path: Where in the document, e.g. ``functions.INSERT.requires``.
        hint: How to fix it, e.g. ``did you mean 'camera_ok'?``.
    """

    message: str
    file: str | None = None
    line: int | None = None
    column: int | None = None
    path: str | None = None
    hint: str | None = None

    def __str__(self) -> str:
        where = ""
        if self.file is not None:
            where = self.file
            if self.line is not None:
                where += f":{self.line}"
                if self.column is not None:
                    where += f":{self.column}"
            where += ": "
        elif self.line is not None:
            where = f"line {self.line}, column {self.column or 1}: "
        text = f"{where}{self.message}"
        if self.path and self.file is None:
            text += f" (at {self.path})"
        if self.hint:
            text += f" ({self.hint})"
        return text


class SpecError(MedVLAError):
    """A task spec (or an expression in it) is invalid.

    Holds every issue found, so a user can fix them all in one pass.
    """

    def __init__(self, issues: Sequence[SpecIssue] | SpecIssue | str) -> None:
        if isinstance(issues, str):
            issues = [SpecIssue(issues)]
        elif isinstance(issues, SpecIssue):
            issues = [issues]
        self.issues: tuple[SpecIssue, ...] = tuple(issues)
        if not self.issues:
            self.issues = (SpecIssue("invalid spec"),)
        super().__init__(str(self))

    def __str__(self) -> str:
        return "\n".join(str(i) for i in self.issues)

    @property
    def first(self) -> SpecIssue:
        """The first issue found."""
        return self.issues[0]


class CertificateError(MedVLAError):
    """A proof certificate is missing, malformed or does not match the spec."""


class AuditError(MedVLAError):
    """The audit log cannot be written or continued safely."""


class ConformError(MedVLAError):
    """An audit log cannot be checked against a spec: unreadable, broken, or another spec's.

    (A log that can be read but is not a path of the proved system is an outcome, a
    :class:`~medvla_safety.analysis.conform.ConformResult` with a divergence, not this error.)
    """


class GateConfigError(MedVLAError):
    """The gate was configured in a way that cannot be enforced."""


class MissingDependencyError(MedVLAError, ImportError):
    """An optional part was used without its extra installed."""

    def __init__(self, what: str, extra: str, module: str) -> None:
        self.what = what
        self.extra = extra
        self.module = module
        super().__init__(
            f"{what} needs the optional module '{module}', which is not installed; "
            f"install it with: pip install 'medvla-safety[{extra}]'"
        )


def closest(name: str, candidates: Iterable[str]) -> str | None:
    """The candidate nearest to ``name``, or None when nothing is close.

    Case-insensitive matches win over spelling matches.

    Example:
        >>> closest("camra_ok", ["camera_ok", "focus"])
        'camera_ok'
    """
    pool = list(candidates)
    for cand in pool:
        if cand.lower() == name.lower():
            return cand
    lowered = {c.lower(): c for c in pool}
    hits = difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.6)
    return lowered[hits[0]] if hits else None


def did_you_mean(name: str, candidates: Iterable[str]) -> str | None:
    """A ``did you mean 'x'?`` hint, or None.

    Example:
        >>> did_you_mean("INSRT", ["INSERT", "E_STOP"])
        "did you mean 'INSERT'?"
    """
    hit = closest(name, candidates)
    return f"did you mean '{hit}'?" if hit is not None else None
