"""Proposers by versioned id: the entry points (this project's, third parties') and runtime ones.

Every proposer is an entry point in the group ``medvla_safety.proposers`` whose name is the
proposer's versioned id; the built-ins are this distribution's own, in its ``pyproject.toml``,
so adding one is one line there. A third party ships theirs the same way::

    [project.entry-points."medvla_safety.proposers"]
    "my-policy-v1" = "my_package.policy:MyProposer"

The target is any callable taking keyword options and returning a
:class:`~medvla_safety.runtime.loop.Proposer` whose ``id`` is that name. This distribution's
entry points come first and cannot be shadowed by another's. Short names (``scripted``) are
the kernel's one rule, :func:`medvla_safety.analysis.plugins.short_names`, over every id.
Nothing heavy is imported until :func:`create` asks for a proposer that needs it.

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Final, Literal

from medvla_policy.errors import ProposerOptionError, UnknownProposerError
from medvla_safety.analysis.plugins import (
    PROPOSER_GROUP,
    check_options,
    declared,
    is_import_string,
    is_versioned_id,
    load_import_string,
    register_proposer,
    runtime_proposers,
    short_names,
    unregister_proposer,
)
from medvla_safety.errors import closest
from medvla_safety.runtime.loop import Proposer

__all__ = [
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

#: The entry-point group every proposer registers under (the built-ins too).
ENTRY_POINT_GROUP: Final = PROPOSER_GROUP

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


def _entry_points() -> dict[str, Registration]:
    out: dict[str, Registration] = {}
    for pid, ep in declared(ENTRY_POINT_GROUP).items():
        if is_versioned_id(pid):
            origin: Literal["builtin", "entry-point"] = "builtin" if ep.own else "entry-point"
            out[pid] = Registration(pid, ep.target, origin, ep.distribution)
    return out


def _all() -> dict[str, Registration]:
    regs = _entry_points()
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
    """The short names and the ids they stand for (the kernel's one rule over every id).

    Example:
        >>> aliases()["scripted"], aliases()["always-insert"]
        ('scripted-expert-v1', 'always-insert-v1')
    """
    return MappingProxyType(short_names(available()))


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
    short = short_names(tuple(ids))
    if name in short:
        return short[name]
    suggestion = closest(name, [*ids, *short])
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
    builtin = _entry_points().get(proposer_id)
    if builtin is not None and builtin.origin == "builtin":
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
