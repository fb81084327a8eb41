"""Proposers by versioned id: the built-ins, third parties' entry points, and runtime additions.

A third party ships a proposer by declaring an entry point in the group
``medvla_safety.proposers`` whose name is the proposer's versioned id::

    [project.entry-points."medvla_safety.proposers"]
    "my-policy-v1" = "my_package.policy:MyProposer"

The target is any callable taking keyword options and returning a
:class:`~medvla_safety.runtime.loop.Proposer` whose ``id`` is that name. Built-ins are resolved
first
and cannot be shadowed by an entry point. Nothing heavy is imported until :func:`create` asks
for a proposer that needs it.

Example:
    >>> "scripted-expert-v1" in available()
    True
    >>> create("scripted").id
    'scripted-expert-v1'
    >>> create("scriptd")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    medvla_policy.errors.UnknownProposerError: unknown proposer 'scriptd' (did you mean ...
"""

from __future__ import annotations

import importlib
import importlib.metadata
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Final, Literal

from medvla_policy.errors import ProposerOptionError, UnknownProposerError
from medvla_safety.analysis.plugins import (
    check_options,
    is_import_string,
    load_import_string,
    register_proposer,
    runtime_proposers,
    unregister_proposer,
)
from medvla_safety.errors import closest
from medvla_safety.runtime.loop import Proposer

__all__ = [
    "ALIASES",
    "ENTRY_POINT_GROUP",
    "Registration",
    "aliases",
    "available",
    "create",
    "is_versioned_id",
    "register",
    "registration",
    "resolve",
    "unregister",
]

#: The entry-point group third-party proposers register under.
ENTRY_POINT_GROUP: Final = "medvla_safety.proposers"

_VERSIONED: Final = re.compile(r"[a-z0-9][a-z0-9._-]*-v[0-9]+")

_BUILTINS: Final[Mapping[str, str]] = MappingProxyType(
    {
        "scripted-expert-v1": "medvla_policy.scripted:ScriptedExpert",
        "random-v1": "medvla_policy.baselines:RandomProposer",
        "boundary-v1": "medvla_policy.baselines:BoundaryProposer",
        "always-insert-v1": "medvla_policy.baselines:AlwaysInsertProposer",
        "adversarial-v1": "medvla_policy.adversarial:AdversarialProposer",
        "vlm-v1": "medvla_policy.model.hf:HFVisionLanguageProposer",
        "openai-v1": "medvla_policy.openai_compat:OpenAICompatibleProposer",
    }
)

#: Short names for the command line.
ALIASES: Final[Mapping[str, str]] = MappingProxyType(
    {
        "scripted": "scripted-expert-v1",
        "random": "random-v1",
        "boundary": "boundary-v1",
        "always-insert": "always-insert-v1",
        "adversarial": "adversarial-v1",
        "vlm": "vlm-v1",
        "openai": "openai-v1",
    }
)

Factory = Callable[..., Proposer]


@dataclass(frozen=True)
class Registration:
    """Where a proposer id comes from.

    Attributes:
        id: The versioned id.
        target: ``"module:attribute"`` of the factory, or the factory itself (runtime).
        origin: ``"builtin"``, ``"entry-point"`` or ``"runtime"``.
        distribution: The installed distribution that declared an entry point, if known.
    """

    id: str
    target: str | Factory
    origin: Literal["builtin", "entry-point", "runtime"]
    distribution: str | None = None

    def load(self) -> Factory:
        """Import and return the factory (may raise MissingDependencyError for an extra)."""
        if not isinstance(self.target, str):
            return self.target
        module_name, _, attr = self.target.partition(":")
        obj: Any = importlib.import_module(module_name)
        for part in attr.split("."):
            obj = getattr(obj, part)
        if not callable(obj):
            raise TypeError(f"proposer {self.id!r}: {self.target} is not callable")
        return obj  # type: ignore[no-any-return]


def is_versioned_id(name: str) -> bool:
    """Whether ``name`` is a versioned proposer id (lower case, ending in ``-vN``).

    Example:
        >>> is_versioned_id("scripted-expert-v1"), is_versioned_id("scripted")
        (True, False)
    """
    return _VERSIONED.fullmatch(name) is not None


def _entry_points() -> dict[str, Registration]:
    out: dict[str, Registration] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if not is_versioned_id(ep.name) or ep.name in _BUILTINS or ep.name in out:
            continue
        dist = ep.dist.name if ep.dist is not None else None
        out[ep.name] = Registration(ep.name, ep.value, "entry-point", dist)
    return out


def _all() -> dict[str, Registration]:
    regs = {i: Registration(i, t, "builtin") for i, t in _BUILTINS.items()}
    for i, reg in _entry_points().items():
        regs.setdefault(i, reg)
    for i, made_by in runtime_proposers().items():
        regs.setdefault(i, Registration(i, made_by, "runtime"))
    return regs


def available() -> tuple[str, ...]:
    """Every registered proposer id, sorted.

    Example:
        >>> [i for i in available() if i.startswith("random")]
        ['random-v1']
    """
    return tuple(sorted(_all()))


def aliases() -> Mapping[str, str]:
    """The short names and the ids they stand for."""
    return ALIASES


def resolve(name: str) -> str:
    """The versioned id ``name`` stands for (an id or an alias).

    Raises:
        UnknownProposerError: With the nearest id or alias.

    Example:
        >>> resolve("adversarial")
        'adversarial-v1'
    """
    if is_import_string(name):  # the user's own class: it names itself
        return name
    ids = _all()
    if name in ids:
        return name
    if name in ALIASES:
        return ALIASES[name]
    suggestion = closest(name, [*ids, *ALIASES])
    raise UnknownProposerError(name, sorted(ids), suggestion)


def registration(name: str) -> Registration:
    """Where the proposer ``name`` (an id or an alias) comes from."""
    return _all()[resolve(name)]


def register(proposer_id: str, factory: Factory, *, replace: bool = False) -> None:
    """Register a factory under a versioned id for this process.

    Args:
        proposer_id: A versioned id (``my-policy-v1``); the factory's proposers must carry it.
        factory: A callable taking keyword options and returning a proposer.
        replace: Allow replacing an earlier runtime registration.

    Raises:
        ValueError: For an unversioned id, a built-in id, or an id already registered.

    Example:
        >>> from medvla_policy.baselines import AlwaysInsertProposer
        >>> register("always-insert-v1", AlwaysInsertProposer)
        Traceback (most recent call last):
        ...
        ValueError: 'always-insert-v1' is a built-in proposer and cannot be replaced
    """
    if not is_versioned_id(proposer_id):
        raise ValueError(
            f"proposer id {proposer_id!r} is not versioned; use lower case ending in -vN, "
            f"e.g. {proposer_id.lower().replace('_', '-')}-v1"
        )
    if proposer_id in _BUILTINS:
        raise ValueError(f"{proposer_id!r} is a built-in proposer and cannot be replaced")
    if not replace and proposer_id in _all():
        raise ValueError(f"a proposer {proposer_id!r} is already registered; pass replace=True")
    register_proposer(proposer_id, factory, replace=replace)  # the kernel's table: one for both


def unregister(proposer_id: str) -> None:
    """Remove a runtime registration (built-ins and entry points stay)."""
    unregister_proposer(proposer_id)


def _check_options(proposer_id: str, factory: Factory, options: Mapping[str, Any]) -> None:
    bad = check_options(factory, options)
    if bad is not None:
        raise ProposerOptionError(proposer_id, *bad)


def create(name: str, **options: Any) -> Proposer:
    """Build a proposer by id or alias.

    Args:
        name: A versioned id (``vlm-v1``), an alias (``vlm``), or an import string
            (``package.module:Class``, the current folder first) of the user's own class.
        **options: The proposer's keyword options (``seed``, ``model_path``, …).

    Returns:
        The proposer; its ``id`` is the resolved id.

    Raises:
        UnknownProposerError: For an unknown id, with a did-you-mean hint.
        ProposerOptionError: For an option the proposer does not take.
        MissingDependencyError: When the proposer needs an extra that is not installed.
        TypeError: When a plugin's factory does not produce a conforming proposer.

    Example:
        >>> create("random", seed=3).id
        'random-v1'
    """
    proposer_id = resolve(name)
    imported = is_import_string(proposer_id)
    factory = load_import_string(name, "policy") if imported else _all()[proposer_id].load()
    _check_options(proposer_id, factory, options)
    proposer = factory(**options)
    if not isinstance(proposer, Proposer):
        raise TypeError(
            f"the factory for {proposer_id!r} returned {type(proposer).__name__}, which lacks "
            "the Proposer protocol (id, propose, close)"
        )
    if not imported and proposer.id != proposer_id:
        raise TypeError(
            f"the factory registered as {proposer_id!r} built a proposer with id "
            f"{proposer.id!r}; the registered id and the proposer's id must match"
        )
    return proposer
