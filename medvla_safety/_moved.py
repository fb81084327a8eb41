"""Old deep import paths of moved kernel modules: a marked, tested alias (deprecated).

The kernel's layers are folders (``medvla_safety.runtime``, ``.analysis``, ``.outputs``; see
docs/architecture.md). Code written against the old paths (``import medvla_safety.gate``,
``from medvla_safety.prove import prove``) keeps working: importing an old path gives the
module at its new path (the same module object, so ``isinstance``, ``mock.patch`` and
pickles agree) and warns with a :class:`DeprecationWarning` that names the new path. The
public facade (``from medvla_safety import Gate``) is unchanged and never warns.

Only the paths in :data:`MOVED` are aliased; nothing else is looked up here. Type checkers
do not see the aliases: update the imports (the warning says to what).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType

__all__ = ["GONE", "MOVED", "install", "new_name"]

# -- the table (written by relayout.py) --
MOVED: dict[str, str] = {
    "medvla_safety.assurance": "medvla_safety.outputs.assurance",
    "medvla_safety.audit": "medvla_safety.runtime.audit",
    "medvla_safety.certify": "medvla_safety.analysis.certify",
    "medvla_safety.cli": "medvla_safety.outputs.cli",
    "medvla_safety.conform": "medvla_safety.analysis.conform",
    "medvla_safety.deadline": "medvla_safety.runtime.deadline",
    "medvla_safety.executor": "medvla_safety.analysis.executor",
    "medvla_safety.expr": "medvla_safety.runtime.expr",
    "medvla_safety.fuzz": "medvla_safety.analysis.fuzz",
    "medvla_safety.gate": "medvla_safety.runtime.gate",
    "medvla_safety.integrations": "medvla_safety.runtime.integrations",
    "medvla_safety.learning": "medvla_safety.outputs.evidence.learning",
    "medvla_safety.loop": "medvla_safety.runtime.loop",
    "medvla_safety.mutate": "medvla_safety.analysis.mutate",
    "medvla_safety.oracle": "medvla_safety.analysis.oracle",
    "medvla_safety.plants": "medvla_safety.analysis.plants",
    "medvla_safety.plugins": "medvla_safety.analysis.plugins",
    "medvla_safety.problems": "medvla_safety.analysis.problems",
    "medvla_safety.proposer": "medvla_safety.runtime.proposer",
    "medvla_safety.prove": "medvla_safety.analysis.prove",
    "medvla_safety.report": "medvla_safety.outputs.report",
    "medvla_safety.report.evidence": "medvla_safety.outputs.evidence.readers",
    "medvla_safety.report.inputs": "medvla_safety.outputs.evidence.inputs",
    "medvla_safety.report.provenance": "medvla_safety.outputs.evidence.provenance",
    "medvla_safety.report.traceability": "medvla_safety.outputs.evidence.traceability",
    "medvla_safety.shield": "medvla_safety.runtime.shield",
    "medvla_safety.spec": "medvla_safety.runtime.spec",
    "medvla_safety.testing": "medvla_safety.analysis.testing",
    "medvla_safety.trials": "medvla_safety.runtime.trials",
}
# -- end of the table --
"""Old dotted prefix -> new dotted prefix (the longest matching prefix wins)."""

GONE: dict[str, str] = {
    "medvla_safety.report.models": "the policy side's report section, medvla_policy.report_section",
}
"""Old paths whose module left the kernel: importing one fails with where it went (the kernel
imports no policy, not even through an alias)."""


def new_name(old: str) -> str | None:
    """The new name of the module ``old`` names, None when it was not moved.

    Example:
        >>> new_name("medvla_safety.errors") is None
        True
    """
    parts = old.split(".")
    for n in range(len(parts), 1, -1):
        new = MOVED.get(".".join(parts[:n]))
        if new is not None:
            return ".".join([new, *parts[n:]])
    return None


class _Alias(importlib.abc.Loader):
    """Loads an old path as the module at its new path (no second copy)."""

    def __init__(self, new: str) -> None:
        self.new = new
        self.spec: importlib.machinery.ModuleSpec | None = None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(
            f"{spec.name} moved to {self.new}: import it from there (the old path is an alias "
            "that will be removed)",
            DeprecationWarning,
            stacklevel=2,
        )
        module = importlib.import_module(self.new)
        self.spec = module.__spec__  # the import machinery sets the alias's; put it back
        return module

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the module ran under its new name (its own spec is restored)."""
        module.__spec__ = self.spec


class _Finder(importlib.abc.MetaPathFinder):
    """Finds the old paths of :data:`MOVED` (and only those)."""

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None = None,
        target: ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname in GONE:
            raise ModuleNotFoundError(
                f"{fullname} left the kernel: it is now {GONE[fullname]}", name=fullname
            )
        new = new_name(fullname) if fullname.startswith("medvla_safety.") else None
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias(new))


_FINDER = _Finder()


def install() -> None:
    """Put the alias finder first on ``sys.meta_path`` (once)."""
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)
