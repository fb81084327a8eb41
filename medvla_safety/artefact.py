"""The base of the typed JSON artefacts: proof, mutation, fuzz and trials files.

The writer and every reader of each file share one pydantic model.

Readers must keep working on files written by newer versions, so unknown keys are kept; the
models are frozen, and derived verdicts are properties of the model (said once).
"""

from __future__ import annotations

from pathlib import Path
from typing import Self

from pydantic import BaseModel, ConfigDict

__all__ = ["Artefact"]


class Artefact(BaseModel):
    """A typed JSON artefact: unknown keys kept, frozen, read and validated from a file."""

    model_config = ConfigDict(extra="allow", frozen=True)

    @classmethod
    def read(cls, path: str | Path) -> Self:
        """Read and validate the artefact file at ``path``."""
        return cls.model_validate_json(Path(path).read_text(encoding="utf-8"))
