"""The report's inputs: a directory of evidence files, each part optional, every file hashed.

The directory holds what the other commands wrote (any of them may be missing)::

    proof.json            medvla-safety prove SPEC --format json
    certificate.json      medvla-safety prove SPEC --certificate FILE
    certify.json          medvla-safety certify certificate.json --out FILE
    mutation.json         medvla-safety mutate SPEC --out FILE
    fuzz/fuzz.json        medvla-safety fuzz --out DIR
    fuzz/cases/*.json     (written by the same fuzz run)
    audit.jsonl           a gate's hash-chained audit log
    trials.json           medvla-safety simulate --out FILE (frames next to it)

A missing part is recorded as missing, an unreadable one with its error; nothing is skipped
silently.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from pydantic import ValidationError

from medvla_safety.artefact import Artefact
from medvla_safety.canonical import sha256_file
from medvla_safety.errors import MedVLAError

if TYPE_CHECKING:
    from medvla_safety.analysis.certify.artefact import CertifyArtefact
    from medvla_safety.analysis.fuzz.artefact import FuzzArtefact
    from medvla_safety.analysis.mutate import MutationArtefact
    from medvla_safety.analysis.prove.artefact import ProofArtefact
    from medvla_safety.runtime.trials import TrialsArtefact

__all__ = [
    "PARTS",
    "InputFile",
    "Part",
    "ReportError",
    "ReportInputs",
    "artefact_models",
    "read_inputs",
    "sha256_file",
]

PartStatus = Literal["ok", "missing", "unreadable"]

PARTS: dict[str, tuple[str, str]] = {
    "proof": ("proof.json", "medvla-safety prove SPEC --format json > proof.json"),
    "certificate": ("certificate.json", "medvla-safety prove SPEC --certificate certificate.json"),
    "certify": ("certify.json", "medvla-safety certify certificate.json --out certify.json"),
    "mutation": ("mutation.json", "medvla-safety mutate SPEC --out mutation.json"),
    "fuzz": ("fuzz/fuzz.json", "medvla-safety fuzz --spec SPEC --out fuzz"),
    "trials": ("trials.json", "medvla-safety simulate --out trials.json --record frames"),
    "audit": ("audit.jsonl", "a gate built with Gate.from_spec(..., audit='audit.jsonl')"),
}
"""Each part: its path inside the inputs directory and the command that makes it."""

_A = TypeVar("_A", bound=Artefact)


def artefact_models() -> dict[str, type[Artefact]]:
    """The typed artefact of each part that has one (its writer and every reader share it)."""
    from medvla_safety.analysis.certify.artefact import CertifyArtefact
    from medvla_safety.analysis.fuzz.artefact import FuzzArtefact
    from medvla_safety.analysis.mutate import MutationArtefact
    from medvla_safety.analysis.prove.artefact import ProofArtefact
    from medvla_safety.runtime.trials import TrialsArtefact

    return {
        "proof": ProofArtefact,
        "certify": CertifyArtefact,
        "mutation": MutationArtefact,
        "fuzz": FuzzArtefact,
        "trials": TrialsArtefact,
    }


class ReportError(MedVLAError):
    """The report cannot be built as asked (no inputs directory, an unknown format)."""


@dataclass(frozen=True)
class InputFile:
    """One file of the inputs directory, identified by its content.

    Attributes:
        path: The path relative to the inputs directory, with ``/`` separators.
        size: Its size in bytes.
        sha256: The sha256 of its bytes.
    """

    path: str
    size: int
    sha256: str


@dataclass(frozen=True)
class Part:
    """One part of the evidence (proof, certificate, mutation, fuzz, trials, audit).

    Attributes:
        name: The part's name (a key of :data:`PARTS`).
        path: Where it is expected, relative to the inputs directory.
        status: ``ok``, ``missing`` or ``unreadable``.
        data: The parsed JSON document (None for the audit log and unless ``ok``).
        artefact: The document as its typed artefact (proof, mutation, fuzz, trials; None
            for the others and unless ``ok``).
        error: Why it could not be read.
        command: The command that makes it, for the "not run" note.
    """

    name: str
    path: str
    status: PartStatus
    data: dict[str, Any] | None = None
    artefact: Artefact | None = None
    error: str | None = None
    command: str = ""

    @property
    def ok(self) -> bool:
        """True when the part was found and read."""
        return self.status == "ok"


@dataclass(frozen=True)
class ReportInputs:
    """Everything found in an inputs directory.

    Attributes:
        root: The inputs directory.
        files: Every file in it, sorted by path, with its sha256.
        parts: The evidence parts by name (every key of :data:`PARTS` is present).
        cases: The fuzz case files (relative paths), sorted.
    """

    root: Path
    files: tuple[InputFile, ...]
    parts: dict[str, Part]
    cases: tuple[str, ...]

    def part(self, name: str) -> Part:
        """The part called ``name``."""
        return self.parts[name]

    def data(self, name: str) -> dict[str, Any] | None:
        """The parsed document of part ``name``, or None when it is missing or unreadable."""
        return self.parts[name].data

    def _typed(self, name: str, kind: type[_A]) -> _A | None:
        art = self.parts[name].artefact
        return art if isinstance(art, kind) else None

    def proof(self) -> ProofArtefact | None:
        """``proof.json`` as its typed artefact, or None when it is missing or unreadable."""
        from medvla_safety.analysis.prove.artefact import ProofArtefact

        return self._typed("proof", ProofArtefact)

    def certify(self) -> CertifyArtefact | None:
        """``certify.json`` as its typed artefact, or None when it is missing or unreadable."""
        from medvla_safety.analysis.certify.artefact import CertifyArtefact

        return self._typed("certify", CertifyArtefact)

    def mutation(self) -> MutationArtefact | None:
        """``mutation.json`` as its typed artefact, or None when it is missing or unreadable."""
        from medvla_safety.analysis.mutate import MutationArtefact

        return self._typed("mutation", MutationArtefact)

    def fuzz(self) -> FuzzArtefact | None:
        """``fuzz/fuzz.json`` as its typed artefact, or None when it is missing or unreadable."""
        from medvla_safety.analysis.fuzz.artefact import FuzzArtefact

        return self._typed("fuzz", FuzzArtefact)

    def trials(self) -> TrialsArtefact | None:
        """``trials.json`` as its typed artefact, or None when it is missing or unreadable."""
        from medvla_safety.runtime.trials import TrialsArtefact

        return self._typed("trials", TrialsArtefact)

    def file(self, relative: str) -> InputFile | None:
        """The hashed entry of one input file."""
        for f in self.files:
            if f.path == relative:
                return f
        return None


def _read_json(root: Path, name: str) -> Part:
    relative, command = PARTS[name]
    path = root / relative
    if not path.is_file():
        return Part(name, relative, "missing", command=command)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        return Part(name, relative, "unreadable", error=f"cannot read: {exc}", command=command)
    except ValueError as exc:
        return Part(name, relative, "unreadable", error=f"not valid JSON: {exc}", command=command)
    if not isinstance(data, dict):
        return Part(
            name,
            relative,
            "unreadable",
            error=f"expected a JSON object, found {type(data).__name__}",
            command=command,
        )
    model = artefact_models().get(name)
    if model is None:
        return Part(name, relative, "ok", data=data, command=command)
    try:
        artefact = model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first.get("loc", ())) or "top level"
        return Part(
            name,
            relative,
            "unreadable",
            error=f"not a valid {relative}: {first.get('msg')} at {where}",
            command=command,
        )
    return Part(name, relative, "ok", data=data, artefact=artefact, command=command)


def read_inputs(root: str | Path, exclude: Iterable[str | Path] = ()) -> ReportInputs:
    """Read and hash an inputs directory.

    Args:
        root: The directory.
        exclude: Folders inside it that are not inputs (e.g. the report's own output folder
            when it lies inside the inputs directory).

    Raises:
        ReportError: When ``root`` is not a directory.

    Example:
        >>> import tempfile
        >>> found = read_inputs(tempfile.mkdtemp())
        >>> found.part("proof").status
        'missing'
    """
    root = Path(root)
    if not root.is_dir():
        raise ReportError(f"the inputs directory {root} does not exist or is not a directory")
    skip = [Path(e).resolve() for e in exclude]
    files = []
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        if any(path.resolve().is_relative_to(e) for e in skip):
            continue
        try:
            files.append(
                InputFile(path.relative_to(root).as_posix(), path.stat().st_size, sha256_file(path))
            )
        except OSError:
            files.append(InputFile(path.relative_to(root).as_posix(), 0, "unreadable"))
    parts = {name: _read_json(root, name) for name in PARTS if name != "audit"}
    audit_rel, audit_cmd = PARTS["audit"]
    parts["audit"] = Part(
        "audit", audit_rel, "ok" if (root / audit_rel).is_file() else "missing", command=audit_cmd
    )
    cases = tuple(
        p.relative_to(root).as_posix() for p in sorted((root / "fuzz" / "cases").glob("*.json"))
    )
    return ReportInputs(root, tuple(files), parts, cases)
