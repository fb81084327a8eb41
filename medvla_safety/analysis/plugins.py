"""Finding proposers and plants by name, for the CLI, campaigns and case files.

The kernel names no policy and no simulator: both plug in through entry points.

* **Proposers** are the ``medvla_safety.proposers`` entry points (name: the versioned id,
  ``scripted-expert-v1``; this project's own come first, so another distribution cannot
  shadow them) and the factories registered at run time with :func:`register_proposer`. A
  *short name* stands for the one id it begins: the id without its ``-vN`` (``always-insert``)
  or its first word (``scripted`` for ``scripted-expert-v1``), when no other id shares it.
* **Plants** (plant factories for scenario fuzzing and trials) are the kernel's own ``spec``
  (:class:`~medvla_safety.analysis.plants.SpecPlantFactory`, built from any spec) and ``fake`` (the
  implantation task's kinematic fake), and the ``medvla_safety.plants`` entry points (``sim``:
  the MuJoCo platform).

Both also take an *import string*, ``package.module:Attribute`` (the form uvicorn and gunicorn
use), naming the user's own class or factory; the current folder is searched first, so
``controller:ToyPolicy`` finds ``./controller.py``. The constructor contract: the attribute
is called with the ``--option key=value`` pairs as keyword arguments and returns, for a
policy, a :class:`~medvla_safety.runtime.loop.Proposer` (``propose(ProposerInput) ->
ProposerReply``,
``close()``, an ``id``), and for a plant, a plant factory (called with a fault schedule, it
returns a plant; see :class:`~medvla_safety.analysis.testing.fakes.FakePlantFactory`).

A proposer written for one task says so with a ``serves`` attribute (the spec ids it is for);
:func:`check_serves` refuses it any other spec. A plant factory written for one task has a
``spec_id``, and :func:`plant_factory` refuses it any other spec.
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import inspect
import os
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from medvla_safety.errors import MedVLAError, MissingDependencyError, closest
from medvla_safety.runtime.loop import Proposer

__all__ = [
    "PLANTS",
    "PLANT_GROUP",
    "PROPOSER_GROUP",
    "Declared",
    "check_options",
    "check_serves",
    "create_proposer",
    "declared",
    "is_import_string",
    "is_versioned_id",
    "load_import_string",
    "plant_factory",
    "plant_kinds",
    "proposer_factory",
    "proposer_ids",
    "register_proposer",
    "resolve_proposer",
    "runtime_proposers",
    "short_names",
    "unregister_proposer",
]

PROPOSER_GROUP = "medvla_safety.proposers"
"""The entry-point group proposers declare themselves in (name: the versioned id)."""
PLANT_GROUP = "medvla_safety.plants"
"""The entry-point group plant factories declare themselves in (name: the plant kind)."""
OWN_DISTRIBUTION = "medvla-safety"

_VERSIONED = re.compile(r"[a-z0-9][a-z0-9._-]*-v[0-9]+")

_IMPORT_STRING = re.compile(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*")


def is_versioned_id(name: str) -> bool:
    """Whether ``name`` is a versioned proposer id (lower case, ending in ``-vN``).

    Example:
        >>> is_versioned_id("scripted-expert-v1"), is_versioned_id("scripted")
        (True, False)
    """
    return _VERSIONED.fullmatch(name) is not None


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
    "spec": "medvla_safety.analysis.plants:SpecPlantFactory",
    "fake": "medvla_safety.analysis.testing.fakes:FakePlantFactory",
}
"""The kernel's own plants; the others come from the ``medvla_safety.plants`` entry points."""

Factory = Callable[..., Proposer]
_runtime: dict[str, Factory] = {}


@dataclass(frozen=True)
class Declared:
    """One entry point of a group, as the registries read it.

    Attributes:
        name: The entry point's name (a proposer's versioned id, a plant's kind).
        target: Its ``module:attr``.
        distribution: The installed distribution that declares it, if known.
    """

    name: str
    target: str
    distribution: str | None = None

    @property
    def own(self) -> bool:
        """Declared by this project's own distribution: a built-in, which no other shadows."""
        name = (self.distribution or "").lower().replace("_", "-")
        return name == OWN_DISTRIBUTION


def declared(group: str) -> dict[str, Declared]:
    """Each name of an entry-point group, this project's own distribution first.

    The built-in proposers and plants are this distribution's own entry points (declared in
    its ``pyproject.toml``), so a name another distribution also declares stays the built-in.
    """
    found: dict[str, Declared] = {}
    eps = [
        Declared(ep.name, ep.value, getattr(getattr(ep, "dist", None), "name", None))
        for ep in importlib.metadata.entry_points(group=group)
    ]
    for ep in sorted(eps, key=lambda e: not e.own):
        found.setdefault(ep.name, ep)
    return found


def _entry_points(group: str) -> dict[str, str]:
    """Each name of a group and its ``module:attr``, this project's own distribution first."""
    return {n: d.target for n, d in declared(group).items()}


def _load_target(target: str, what: str) -> Any:
    module_name, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module_name)
    for part in attr.split("."):
        obj = getattr(obj, part)
    if not callable(obj):
        raise MedVLAError(f"{what} {target!r} is not callable")
    return obj


def register_proposer(proposer_id: str, factory: Factory, *, replace: bool = False) -> None:
    """Register a proposer factory under a versioned id for this process.

    Raises:
        ValueError: For an unversioned id, an id an entry point declares, or one already
            registered (without ``replace``).
    """
    if not is_versioned_id(proposer_id):
        raise ValueError(
            f"proposer id {proposer_id!r} is not versioned; use lower case ending in -vN, "
            f"e.g. {proposer_id.lower().replace('_', '-')}-v1"
        )
    if proposer_id in _entry_points(PROPOSER_GROUP):
        raise ValueError(f"{proposer_id!r} is an installed proposer and cannot be replaced")
    if not replace and proposer_id in _runtime:
        raise ValueError(f"a proposer {proposer_id!r} is already registered; pass replace=True")
    _runtime[proposer_id] = factory


def unregister_proposer(proposer_id: str) -> None:
    """Remove a run-time registration (entry points stay)."""
    _runtime.pop(proposer_id, None)


def runtime_proposers() -> Mapping[str, Factory]:
    """The factories registered at run time, by id."""
    return dict(_runtime)


def proposer_ids() -> tuple[str, ...]:
    """Every proposer id: the entry points' (versioned) and the run-time ones, sorted."""
    ids = {n for n in _entry_points(PROPOSER_GROUP) if is_versioned_id(n)}
    return tuple(sorted(ids | set(_runtime)))


def short_names(ids: tuple[str, ...] | None = None) -> dict[str, str]:
    """Each short name and the one id it stands for: the one rule, for every proposer.

    A short name is an id without its ``-vN`` (``always-insert``) or its first word
    (``scripted`` for ``scripted-expert-v1``), when no other id claims it and it is no id.

    Example:
        >>> short_names(("scripted-expert-v1", "random-v1", "always-insert-v1"))["scripted"]
        'scripted-expert-v1'
    """
    ids = proposer_ids() if ids is None else ids
    claims: dict[str, set[str]] = {}
    for pid in ids:
        base = re.sub(r"-v[0-9]+$", "", pid)
        for name in {base, base.split("-")[0]}:
            claims.setdefault(name, set()).add(pid)
    return {n: next(iter(c)) for n, c in sorted(claims.items()) if len(c) == 1 and n not in ids}


def resolve_proposer(name: str) -> str:
    """The versioned id ``name`` stands for (an id, a short name, or an import string as is).

    Raises:
        MedVLAError: No proposer has that name (with the nearest one).
    """
    if is_import_string(name):
        return name
    ids = proposer_ids()
    if name in ids:
        return name
    short = short_names(ids)
    if name in short:
        return short[name]
    near = closest(name, [*ids, *short])
    hint = f" (did you mean {near!r}?)" if near else ""
    raise MedVLAError(
        f"unknown proposer {name!r}{hint}; available: {', '.join(ids) or 'none'} (or "
        "package.module:Class for your own)"
    )


def check_options(
    factory: Callable[..., Any], options: Mapping[str, Any]
) -> tuple[str, str] | None:
    """The first option ``factory`` does not take, and why (None when it takes them all)."""
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return None
    accepted = [
        n
        for n, p in params.items()
        if p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    ]
    for key in options:
        if key not in accepted:
            near = closest(key, accepted)
            hint = f"did you mean {near!r}? " if near else ""
            return key, f"no such option; {hint}(options: {', '.join(accepted) or 'none'})"
    return None


def create_proposer(policy_id: str, **options: Any) -> Proposer:
    """A proposer by id, short name (``scripted``, ``random``) or import string.

    Raises:
        MedVLAError: When no proposer has that name, an option is not the proposer's, or
            what the factory built is not a proposer with the registered id.
    """
    if is_import_string(policy_id):
        made_here: Proposer = load_import_string(policy_id, "policy")(**options)
        if not isinstance(made_here, Proposer):
            raise MedVLAError(
                f"policy {policy_id!r} built a {type(made_here).__name__}, which lacks the "
                "Proposer protocol (id, propose, close)"
            )
        return made_here
    pid = resolve_proposer(policy_id)
    factory = _runtime.get(pid)
    if factory is None:
        factory = _load_target(_entry_points(PROPOSER_GROUP)[pid], "proposer")
    bad = check_options(factory, options)
    if bad is not None:
        raise MedVLAError(f"{pid}: option {bad[0]!r}: {bad[1]}")
    made = factory(**options)
    if not isinstance(made, Proposer):
        raise MedVLAError(
            f"the factory for {pid!r} returned {type(made).__name__}, which lacks the "
            "Proposer protocol (id, propose, close)"
        )
    if made.id != pid:
        raise MedVLAError(
            f"the factory registered as {pid!r} built a proposer with id {made.id!r}; the "
            "registered id and the proposer's id must match"
        )
    return made


def check_serves(proposer: Any, spec: Any, name: str | None = None) -> None:
    """Refuse a task's proposer (one with ``serves``) for a spec it was not written for.

    Raises:
        MedVLAError: ``spec`` is not among the specs the proposer ``serves``.
    """
    serves = getattr(proposer, "serves", None)
    if spec is None or serves is None or spec.id in serves:
        return
    raise MedVLAError(
        f"policy {name or getattr(proposer, 'id', '?')!r} is written for "
        f"{', '.join(serves)}; it cannot run {spec.id!r} (it proposes that task's functions). "
        "Use a policy for any spec (random, adversarial) or your own: "
        "--policy package.module:Class"
    )


def proposer_factory(
    policy_id: str, options: Mapping[str, Any] | None = None
) -> Callable[[], Proposer]:
    """A picklable zero-argument factory of the proposer (for worker processes)."""
    return functools.partial(create_proposer, policy_id, **dict(options or {}))


def plant_kinds() -> tuple[str, ...]:
    """The plant kinds known: the kernel's, then the entry points'."""
    return (*PLANTS, *(k for k in _entry_points(PLANT_GROUP) if k not in PLANTS))


def plant_factory(kind: str, options: Mapping[str, Any] | None = None, *, spec: Any = None) -> Any:
    """A plant factory by kind (``spec``, ``fake``, ``sim`` or an import string) with its options.

    ``spec`` is the loaded spec the plant must serve: the ``spec`` plant is built from it, and
    a plant written for one task (a factory with a ``spec_id``, as ``fake`` and ``sim`` are
    for the implantation spec) refuses any other spec.

    Raises:
        MedVLAError: For an unknown kind, a ``spec`` plant without a spec, or a task plant
            asked to serve another spec. MissingDependencyError: ``sim`` without MuJoCo.
    """
    if is_import_string(kind):
        made = load_import_string(kind, "plant")(**dict(options or {}))
        _check_serves(kind, made, spec)
        return made
    if kind == "spec":
        if spec is None:
            raise MedVLAError("the 'spec' plant is built from a spec; pass the loaded spec")
        return _load_target(PLANTS["spec"], "plant")(spec, **dict(options or {}))
    target = PLANTS.get(kind) or _entry_points(PLANT_GROUP).get(kind)
    if target is None:
        kinds = plant_kinds()
        near = closest(kind, kinds)
        raise MedVLAError(
            f"unknown plant {kind!r}"
            + (f"; did you mean {near!r}?" if near else "")
            + f" (known: {', '.join(kinds)}, or package.module:Factory for your own; a "
            f"package's plants, {PLANT_GROUP} entry points, appear once it is installed: "
            "pip install -e . after adding one)"
        )
    try:
        cls = _load_target(target, "plant")
    except ImportError as exc:
        module = target.partition(":")[0]
        raise MissingDependencyError(f"the {kind!r} plant", "sim", exc.name or module) from None
    made = cls(**dict(options or {}))
    _check_serves(kind, made, spec)
    return made


def _check_serves(kind: str, factory: Any, spec: Any) -> None:
    """Refuse a task plant (one with a ``spec_id``) for a spec it was not written for."""
    serves = getattr(factory, "spec_id", None)
    if spec is None or serves is None or serves == spec.id:
        return
    raise MedVLAError(
        f"plant {kind!r} is the plant of {serves!r}; it cannot run {spec.id!r} (its variables "
        f"and functions are another task's). Use --plant spec (a plant built from any spec's "
        "own effects and environment rules), or your own plant: --plant package.module:Factory"
    )
