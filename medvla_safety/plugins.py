"""Finding proposers and plants by name, for the CLI, campaigns and case files.

Proposers come from ``policy.registry`` (shipped beside the kernel, imported only when asked
for) or, without it, from the ``medvla_safety.proposers`` entry points. Plants (plant
factories for scenario fuzzing) are ``fake`` (the kernel's kinematic fake) and ``sim`` (the
MuJoCo platform in ``sim/``, imported only when asked for).

Both also take an *import string*, ``package.module:Attribute`` (the form uvicorn and gunicorn
use), naming the user's own class or factory; the current folder is searched first, so
``controller:ToyPolicy`` finds ``./controller.py``. The constructor contract: the attribute
is called with the ``--option key=value`` pairs as keyword arguments and returns, for a
policy, a :class:`~medvla_safety.loop.Proposer` (``propose(ProposerInput) -> ProposerReply``,
``close()``, an ``id``), and for a plant, a plant factory (called with a fault schedule, it
returns a plant; see :class:`~medvla_safety.testing.fakes.FakePlantFactory`).
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import os
import re
import sys
from collections.abc import Callable, Mapping
from typing import Any

from medvla_safety.errors import MedVLAError, MissingDependencyError, closest
from medvla_safety.loop import Proposer

__all__ = [
    "PLANTS",
    "create_proposer",
    "is_import_string",
    "load_import_string",
    "plant_factory",
    "proposer_factory",
]

_IMPORT_STRING = re.compile(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*")


def is_import_string(name: str) -> bool:
    """Whether ``name`` is ``package.module:Attribute``.

    Example:
        >>> is_import_string("controller:ToyPolicy"), is_import_string("scripted")
        (True, False)
    """
    return _IMPORT_STRING.fullmatch(name) is not None


def load_import_string(target: str, what: str = "object") -> Any:
    """The object an import string names (the current folder is searched first).

    Raises:
        MedVLAError: The string is malformed, the module does not import, or it has no such
            attribute, or the attribute is not callable.
    """
    if not is_import_string(target):
        raise MedVLAError(f"{what} {target!r} is not an import string (package.module:Name)")
    module_name, _, attr = target.partition(":")
    here = os.getcwd()
    if here not in sys.path:
        sys.path.insert(0, here)
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise MedVLAError(
            f"cannot import {module_name!r} for {what} {target!r}: {exc} (run from the folder "
            "that holds it, or install it)"
        ) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise MedVLAError(f"module {module_name!r} has no {attr!r} (for {what} {target!r})")
        obj = getattr(obj, part)
    if not callable(obj):
        raise MedVLAError(f"{what} {target!r} is not callable")
    return obj


PLANTS = {
    "fake": "medvla_safety.testing.fakes:FakePlantFactory",
    "sim": "sim.fuzzing:SimPlantFactory",
}


def create_proposer(policy_id: str, **options: Any) -> Proposer:
    """A proposer by id or alias (``scripted``, ``scripted-expert-v1``, an entry point).

    Raises:
        MedVLAError: When no proposer has that name.
    """
    if is_import_string(policy_id):
        made_here: Proposer = load_import_string(policy_id, "policy")(**options)
        if not isinstance(made_here, Proposer):
            raise MedVLAError(
                f"policy {policy_id!r} built a {type(made_here).__name__}, which lacks the "
                "Proposer protocol (id, propose, close)"
            )
        return made_here
    try:
        registry = importlib.import_module("policy.registry")
    except ImportError:
        registry = None
    if registry is not None:
        proposer: Proposer = registry.create(policy_id, **options)
        return proposer
    for ep in importlib.metadata.entry_points(group="medvla_safety.proposers"):
        if ep.name == policy_id:
            made: Proposer = ep.load()(**options)
            return made
    raise MedVLAError(f"unknown proposer {policy_id!r} (the policy package is not installed)")


def proposer_factory(
    policy_id: str, options: Mapping[str, Any] | None = None
) -> Callable[[], Proposer]:
    """A picklable zero-argument factory of the proposer (for worker processes)."""
    return functools.partial(create_proposer, policy_id, **dict(options or {}))


def plant_factory(kind: str, options: Mapping[str, Any] | None = None) -> Any:
    """A plant factory by kind (``fake``, ``sim`` or an import string) with its options.

    Raises:
        MedVLAError: For an unknown kind. MissingDependencyError: ``sim`` without MuJoCo.
    """
    if is_import_string(kind):
        return load_import_string(kind, "plant")(**dict(options or {}))
    target = PLANTS.get(kind)
    if target is None:
        near = closest(kind, PLANTS)
        raise MedVLAError(
            f"unknown plant {kind!r}"
            + (f"; did you mean {near!r}?" if near else f"; known: {', '.join(PLANTS)}")
        )
    module, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        raise MissingDependencyError(f"the {kind!r} plant", "sim", exc.name or module) from None
    return cls(**dict(options or {}))
