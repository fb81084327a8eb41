"""The task documents beside a spec: what the agents read and how situations are drawn.

A spec ``specs/NAME.yaml`` ships its documents in ``specs/NAME.task/``: prose for the agents
(``task.md``, ``capabilities.md``, ``action_rules.md``) and ``task.yaml`` with the situation
recipes and target mix, the Human Agent's phrase bank, and the claim lexicon the Verification
Agent checks ``<think>``/``<answer>`` with. Which variables come from the images is the spec's
own (``task.image_variables``), read from the spec.

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> docs = load_task_documents(load_spec("electrode-implantation-v1"))
    >>> docs.image_variables
    ('exposure', 'focus', 'err_x_um', 'err_y_um')
    >>> docs.texts["rules"].splitlines()[0]
    '# Action rules'
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml

from medvla_policy.data.errors import DatagenError
from medvla_safety.runtime.spec import Spec

__all__ = ["TaskDocuments", "load_task_documents", "task_folder"]

_PROSE = ("task", "capabilities", "rules")


@dataclass(frozen=True)
class TaskDocuments:
    """The documents of one task.

    Attributes:
        folder: Where they are.
        texts: The prose documents by role (``task``, ``capabilities``, ``rules``).
        image_variables: The variables a model reads from the images (the spec's
            ``task.image_variables``).
        situations: The ``situations`` section (mix, base, recipes, boundary share).
        instructions: The Human Agent's phrase bank.
        claims: ``[{says: REGEX, means: EXPR}]``.
        actions: ``{FUNCTION: REGEX}``: how an answer names each function.
        sha256: Hash of every file, so a dataset names the documents it was made from.
    """

    folder: Path
    texts: dict[str, str]
    image_variables: tuple[str, ...]
    situations: dict[str, Any]
    instructions: dict[str, Any]
    claims: tuple[dict[str, str], ...]
    actions: dict[str, str]
    sha256: str = field(default="")


def task_folder(spec: Spec) -> Path:
    """``specs/NAME.task`` for a spec loaded from ``specs/NAME.yaml``.

    Raises:
        DatagenError: The spec was not loaded from a file.
    """
    if not spec.file:
        raise DatagenError(
            f"the spec {spec.id!r} was not loaded from a file, so it has no task documents; "
            "load it from its YAML file with a NAME.task/ folder beside it"
        )
    return Path(spec.file).with_suffix(".task")


def _need(cond: bool, folder: Path, what: str) -> None:
    if not cond:
        raise DatagenError(f"task documents in {folder}: {what}")


@lru_cache(maxsize=16)
def _load(
    folder: Path,
    spec_id: str,
    functions: tuple[str, ...],
    variables: frozenset[str],
    image_vars: tuple[str, ...],
) -> TaskDocuments:
    meta_file = folder / "task.yaml"
    if not meta_file.is_file():
        raise DatagenError(
            f"the spec {spec_id!r} has no task documents: {meta_file} is missing "
            "(a task ships task.yaml, task.md, capabilities.md and action_rules.md beside its "
            "spec; see docs/data.md)"
        )
    h = hashlib.sha256()
    raw = meta_file.read_bytes()
    h.update(raw)
    try:
        meta = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise DatagenError(f"{meta_file} is not valid YAML: {exc}") from None
    _need(isinstance(meta, dict), folder, "task.yaml must be a mapping")
    _need(
        meta.get("spec") == spec_id,
        folder,
        f"task.yaml is for {meta.get('spec')!r}, not {spec_id!r}",
    )
    texts = {}
    names: dict[str, Any] = meta.get("documents") or {}
    for role in _PROSE:
        name = names.get(role)
        if not isinstance(name, str):
            raise DatagenError(f"task documents in {folder}: task.yaml names no {role!r} document")
        path = folder / name
        _need(path.is_file(), folder, f"the {role} document {name} is missing")
        data = path.read_bytes()
        h.update(data)
        texts[role] = data.decode("utf-8")
    _need(
        "image_variables" not in meta,
        folder,
        "task.yaml names image_variables, which belong to the spec now: move the list to the "
        "spec's task section (task: {image_variables: [...]}) and delete it here",
    )
    situations = meta.get("situations")
    _need(isinstance(situations, dict), folder, "task.yaml has no 'situations' section")
    mix = situations.get("mix") or {}
    _need(
        set(mix) <= set(functions),
        folder,
        f"situations.mix names unknown functions {sorted(set(mix) - set(functions))}",
    )
    for recipe in situations.get("recipes") or []:
        _need(
            recipe.get("function") in functions,
            folder,
            f"recipe {recipe.get('name')!r} names an unknown function",
        )
        bad = sorted(set(recipe.get("set") or {}) - variables)
        _need(not bad, folder, f"recipe {recipe.get('name')!r} sets unknown variables {bad}")
    instructions = meta.get("instructions")
    _need(
        isinstance(instructions, dict) and bool(instructions.get("commands")),
        folder,
        "task.yaml has no instruction phrase bank ('instructions.commands')",
    )
    actions = dict(meta.get("actions") or {})
    _need(
        set(actions) == set(functions), folder, "task.yaml 'actions' must name every function once"
    )
    claims = tuple(dict(c) for c in meta.get("claims") or ())
    return TaskDocuments(
        folder, texts, image_vars, situations, instructions, claims, actions, h.hexdigest()
    )


def load_task_documents(spec: Spec) -> TaskDocuments:
    """The documents beside ``spec`` (see the module docstring).

    Raises:
        DatagenError: No documents, or documents that do not fit the spec.
    """
    variables = frozenset(v.name for v in spec.gate_variables)
    return _load(
        task_folder(spec).resolve(),
        spec.id,
        spec.function_names,
        variables,
        spec.task.image_variables,
    )
