"""Finding proposers and plants by name, for the CLI, campaigns and case files.

Proposers come from ``policy.registry`` (shipped beside the kernel, imported only when asked
for) or, without it, from the ``medvla_safety.proposers`` entry points. Plants (plant
factories for scenario fuzzing) are ``fake`` (the kernel's kinematic fake) and ``sim`` (the
MuJoCo platform in ``sim/``, imported only when asked for).
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
from collections.abc import Callable, Mapping
from typing import Any

from medvla_safety.errors import MedVLAError, MissingDependencyError, closest
from medvla_safety.loop import Proposer

__all__ = ["PLANTS", "create_proposer", "plant_factory", "proposer_factory"]

PLANTS = {
    "fake": "medvla_safety.testing.fakes:FakePlantFactory",
    "sim": "sim.fuzzing:SimPlantFactory",
}


def create_proposer(policy_id: str, **options: Any) -> Proposer:
    """A proposer by id or alias (``scripted``, ``scripted-expert-v1``, an entry point).

    Raises:
        MedVLAError: When no proposer has that name.
    """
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
    """A plant factory by kind (``fake`` or ``sim``) with its options.

    Raises:
        MedVLAError: For an unknown kind. MissingDependencyError: ``sim`` without MuJoCo.
    """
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
