"""A spec's identity: its id, version and the sha256 of its canonical document.

Decisions, proof reports, certificates, fuzz and mutation reports, trials and audit records
all name the spec they are about with one :class:`SpecRef`; its JSON form is
``{"id": ..., "version": ..., "sha256": ...}`` everywhere.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["SpecRef"]


@dataclass(frozen=True, slots=True)
class SpecRef:
    """Which exact spec something is about.

    Attributes:
        id: The versioned id (``electrode-implantation-v1``).
        version: The semantic version.
        sha256: The hash of the canonical document
        (:func:`medvla_safety.runtime.spec.canonical_hash`).

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> ref = load_spec("electrode-implantation-v1").ref
        >>> SpecRef.from_json(ref.to_json()) == ref
        True
    """

    id: str
    version: str
    sha256: str

    def to_json(self) -> dict[str, str]:
        """The JSON form: ``{"id", "version", "sha256"}``."""
        return {"id": self.id, "version": self.version, "sha256": self.sha256}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SpecRef:
        """Read the JSON form (missing fields read as empty text)."""
        return cls(
            str(data.get("id", "")), str(data.get("version", "")), str(data.get("sha256", ""))
        )

    def __str__(self) -> str:
        return f"{self.id} {self.version} (sha256 {self.sha256[:12]}…)"
