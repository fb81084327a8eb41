"""How one part of a PROVED verdict was obtained: the one record of it.

The prover builds a :class:`ProofPart` for each part it proves, ``proof.json`` writes it in each
result's ``parts`` and the certificate in each property's ``parts``, and ``medvla-safety
certify`` re-checks what it reads back: the same model in every place, so a part says the
same thing, validated the same way, wherever it is read.

Nothing in a part reaches a solver as text. The one expression it carries, an inductive
invariant, is written in the spec's own expression language: it is parsed here with that
closed grammar (length and nesting limits included), and the checker type-checks it against
the spec's variables and constants before writing any SMT-LIB from the typed AST itself.

Example:
    >>> part = ProofPart(name="main", method="k-induction", k=2, core=("guard:INSERT",))
    >>> ProofPart.model_validate_json(part.model_dump_json()) == part
    True
"""

from __future__ import annotations

import re

from pydantic import BaseModel, ConfigDict, Field, field_validator

from medvla_safety.errors import CertificateError, SpecError
from medvla_safety.runtime.expr.nodes import Expr
from medvla_safety.runtime.expr.parse import Source, parse

__all__ = ["MAX_UNROLLING", "ProofPart", "parse_invariant"]

MAX_UNROLLING = 1000
"""The largest induction depth ``k`` or witness depth a part may name (the checker unrolls
that many steps; a forged ``k`` of 10**9 would never finish)."""

_NAME = r"[^\s|\\]{1,256}"
"""A part or core name: no white space, no SMT-LIB quoting characters, at most 256 long."""


class ProofPart(BaseModel):
    """How one part of a PROVED verdict was obtained: the hint an independent checker needs.

    Attributes:
        name: The part (``main``; ``blocked``/``holds`` of a latch; ``positive``/``decreases``/
            ``bound`` of a termination proof; ``satisfiable:F``/``witness:F`` of ``live``).
        method: ``k-induction``, ``invariant`` (an inductive invariant found by the
            prover, in ``invariant``), ``witness`` (a path of ``depth`` steps from an initial
            state), ``sat`` (a state exists), ``steps-complete``, ``recovery``, ``reset``
            or ``init``.
        k: The induction depth (``k-induction``), at most :data:`MAX_UNROLLING`.
        depth: The witness depth (``witness``), at most :data:`MAX_UNROLLING`.
        core: The named parts of the spec the proof relied on (lemmas included).
        simple_path: The induction step assumed states s_0 … s_k (those up to the violation)
            pairwise distinct.
        invariant: For ``invariant``: a Boolean expression in the spec's own expression
            language over the state variables (e.g. ``x <= 5 and not y <= -1``) that holds
            initially, is preserved by every step and implies the property; None when the
            invariant found could not be translated into that language.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=f"^{_NAME}$")
    method: str = Field(pattern=f"^{_NAME}$")
    k: int | None = Field(None, ge=0, le=MAX_UNROLLING)
    depth: int | None = Field(None, ge=0, le=MAX_UNROLLING)
    core: list[str] = Field(default_factory=list)
    simple_path: bool = False
    invariant: str | None = Field(
        None,
        description="an inductive invariant in the spec's expression language (not SMT-LIB)",
    )

    @field_validator("core")
    @classmethod
    def _core_names(cls, v: list[str]) -> list[str]:
        for name in v:
            if not re.fullmatch(_NAME, name):
                raise ValueError(f"core name {name[:40]!r} is not a spec part's name")
        return v

    @field_validator("invariant")
    @classmethod
    def _invariant_parses(cls, v: str | None) -> str | None:
        if v is not None:
            try:
                parse_invariant(v)
            except CertificateError as exc:  # pydantic reports ValueErrors as malformed input
                raise ValueError(str(exc)) from None
        return v


def _short(text: str) -> str:
    return repr(text if len(text) <= 60 else text[:57] + "...")


def parse_invariant(text: str) -> Expr:
    """The surface AST of a part's invariant, parsed with the spec language's grammar.

    Raises:
        CertificateError: When it is not an expression of the language (a syntax error, an
            SMT-LIB term, longer or more deeply nested than the language allows).
    """
    try:
        return parse(Source(text, line=1, column=1))
    except SpecError as exc:
        raise CertificateError(
            f"invariant {_short(text)} is not an expression of the spec language: {exc.issues[0]}"
        ) from None
