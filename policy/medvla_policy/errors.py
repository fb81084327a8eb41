"""Mistakes in choosing or configuring a proposer (outcomes are replies, never exceptions).

Both classes sit in the package's one exception tree (:class:`~medvla_safety.errors.MedVLAError`)
and also subclass the matching built-in (``LookupError``, ``ValueError``), so plain ``except``
clauses keep working.

Example:
    >>> from medvla_policy.errors import UnknownProposerError
    >>> print(UnknownProposerError("scriptd", ["scripted-expert-v1"], "scripted-expert-v1"))
    unknown proposer 'scriptd' (did you mean 'scripted-expert-v1'?); available: scripted-expert-v1
"""

from __future__ import annotations

from collections.abc import Iterable

from medvla_safety.errors import MedVLAError

__all__ = ["ModelFolderError", "ProposerOptionError", "UnknownProposerError"]


class UnknownProposerError(MedVLAError, LookupError):
    """No proposer is registered under the requested id or alias.

    Attributes:
        name: The id or alias asked for.
        available: The ids that are registered.
        suggestion: The nearest registered id or alias, if any.
    """

    def __init__(self, name: str, available: Iterable[str], suggestion: str | None) -> None:
        self.name = name
        self.available = tuple(available)
        self.suggestion = suggestion
        hint = f" (did you mean {suggestion!r}?)" if suggestion else ""
        known = ", ".join(self.available) or "none"
        super().__init__(f"unknown proposer {name!r}{hint}; available: {known}")

    def __str__(self) -> str:
        return str(self.args[0])


class ProposerOptionError(MedVLAError, ValueError):
    """A proposer was given an option it does not have, or a value it cannot use.

    Attributes:
        proposer: The proposer's id.
        option: The option at fault.
        message: What is wrong and how to fix it.
    """

    def __init__(self, proposer: str, option: str, message: str) -> None:
        self.proposer = proposer
        self.option = option
        self.message = message
        super().__init__(f"{proposer}: option {option!r}: {message}")


class ModelFolderError(MedVLAError, ValueError):
    """A model folder cannot be loaded safely.

    It asks to run its own code, or its weights are not the ones its manifest records.

    Attributes:
        path: The folder.
        message: What is wrong and how to fix it.
    """

    def __init__(self, path: str, message: str) -> None:
        self.path = path
        self.message = message
        super().__init__(f"model folder {path}: {message}")
