"""The base of the typed JSON artefacts: proof, mutation, fuzz, trials and the learning half's.

The writer and every reader of each file share one pydantic model.

Readers must keep working on files written by newer versions, so unknown keys are kept; the
models are frozen, and derived verdicts are properties of the model (said once).
:meth:`Artefact.load` is the reader for files from outside: a missing, unreadable or malformed
file is an :class:`ArtefactError` that names the file, its first problem and the command that
writes it again (:attr:`Artefact.REGENERATE`), never a pydantic traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Self

from pydantic import BaseModel, ConfigDict, ValidationError

from medvla_safety.errors import MedVLAError

__all__ = ["Artefact", "ArtefactError", "problem"]

_MAX_BYTES = 64 * 1024 * 1024


class ArtefactError(MedVLAError, ValueError):
    """An artefact file is missing, unreadable, malformed or of another kind.

    Attributes:
        path: The file.
    """

    def __init__(self, path: str | Path, message: str) -> None:
        self.path = str(path)
        super().__init__(message)


class Artefact(BaseModel):
    """A typed JSON artefact: unknown keys kept, frozen, read and validated from a file."""

    model_config = ConfigDict(extra="allow", frozen=True)

    #: What the file is, for error messages (``an evaluation``).
    WHAT: ClassVar[str] = "an artefact"
    #: The command that writes the file again, for error messages.
    REGENERATE: ClassVar[str] = ""

    @classmethod
    def read(cls, path: str | Path) -> Self:
        """Read and validate the artefact file at ``path``."""
        return cls.model_validate_json(Path(path).read_text(encoding="utf-8"))

    @classmethod
    def load(cls, path: str | Path) -> Self:
        """Read and validate ``path``, with one clear error for every way it can be wrong.

        Raises:
            ArtefactError: The file is missing, larger than 64 MiB, not JSON, or not
                :attr:`WHAT` (its first problem and where, and how to write it again).
        """
        p = Path(path)
        fix = f"; regenerate it with {cls.REGENERATE}" if cls.REGENERATE else ""
        try:
            if p.stat().st_size > _MAX_BYTES:
                raise ArtefactError(p, f"{p} is larger than {_MAX_BYTES >> 20} MiB{fix}")
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ArtefactError(p, f"cannot read {cls.WHAT} from {p}: {exc}{fix}") from None
        try:
            return cls.model_validate_json(text)
        except ValidationError as exc:
            raise ArtefactError(p, f"{p} is not {cls.WHAT}: {problem(exc)}{fix}") from None


def problem(exc: ValidationError) -> str:
    """The first problem of a failed validation, and where (``msg at a.b``)."""
    first = exc.errors()[0]
    where = ".".join(str(x) for x in first.get("loc", ()))
    msg = str(first.get("msg")).removeprefix("Value error, ")
    return f"{msg} at {where or 'top level'}"
