"""Loading specs from files, text, mappings or registered ids."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from medvla_safety.errors import SpecError, SpecIssue, closest
from medvla_safety.runtime.spec.compiled import Spec
from medvla_safety.runtime.spec.compiler import compile_spec
from medvla_safety.runtime.spec.model import SpecModel
from medvla_safety.runtime.spec.yaml_source import Located, load_yaml, read_text

__all__ = ["builtin_specs", "load_spec", "load_spec_text"]


def _issues_from_validation(err: ValidationError, located: Located) -> list[SpecIssue]:
    issues = []
    for e in err.errors():
        loc = tuple(e.get("loc", ()))
        # Keep only the parts of the location that are real keys or indices of the document:
        # pydantic adds the names of union members (``str``, ``BetweenModel``) to it.
        path: list[str | int] = []
        node: Any = located.data
        for part in loc:
            in_dict = isinstance(node, dict) and part in node
            in_list = isinstance(node, list) and isinstance(part, int) and part < len(node)
            if in_dict or in_list:
                path.append(part)
                node = node[part]
        msg = e.get("msg", "invalid value")
        kind = e.get("type", "")
        hint = None
        if kind == "extra_forbidden":
            extra = loc[-1] if loc else "?"
            msg = f"unknown key {extra!r}"
            hint = _key_hint(str(extra), loc)
        elif kind == "missing":
            msg = f"missing required key {loc[-1]!r}" if loc else "missing key"
        elif kind == "string_pattern_mismatch":
            ctx = e.get("ctx", {})
            msg = f"{e.get('input')!r} does not match the required pattern {ctx.get('pattern')}"
        elif kind == "literal_error":
            msg = f"{e.get('input')!r} is not allowed; {msg[0].lower()}{msg[1:]}"
        else:
            msg = (
                f"{msg} (got {e.get('input')!r})"
                if "input" in e and len(repr(e.get("input"))) < 60
                else msg
            )
        issues.append(located.issue(msg, tuple(path), hint))
    # One message per location is enough (unions report every member that failed).
    seen: set[tuple[Any, ...]] = set()
    unique = []
    for found in issues:
        where: tuple[Any, ...] = (found.line, found.column, found.path)
        if where in seen:
            continue
        seen.add(where)
        unique.append(found)
    return unique


def _key_hint(key: str, loc: tuple[Any, ...]) -> str | None:
    if len(loc) == 1:
        near = closest(key, SpecModel.model_fields)
        return f"did you mean {near!r}?" if near else None
    return None


def load_spec_text(text: str, file: str | None = None) -> Spec:
    """Load a spec from YAML text.

    Raises:
        SpecError: With every problem found, each located by file, line and column.
    """
    located = load_yaml(text, file)
    try:
        model = SpecModel.model_validate(located.data)
    except ValidationError as err:
        raise SpecError(_issues_from_validation(err, located)) from None
    return compile_spec(model, located)


def _builtin_dirs() -> list[Path]:
    import medvla_safety

    # the package's folder, however deep this module sits in it
    here = Path(medvla_safety.__file__).resolve().parent
    dirs = [here / "_specs", here.parent / "specs"]
    extra = os.environ.get("MEDVLA_SAFETY_SPEC_PATH")
    if extra:
        dirs = [Path(p) for p in extra.split(os.pathsep) if p] + dirs
    return [d for d in dirs if d.is_dir()]


_ID_LINE = re.compile(r"^id:[ \t]*(['\"]?)([A-Za-z0-9._-]{1,80})\1[ \t]*(?:#.*)?\r?$", re.M)
_HEAD_BYTES = 64 * 1024


def _declared_id(path: Path) -> str | None:
    """The top-level ``id:`` line of a spec file, read from its head without parsing it."""
    try:
        with path.open("rb") as fh:
            head = fh.read(_HEAD_BYTES).decode("utf-8", "replace")
    except OSError:
        return None
    found = _ID_LINE.search(head)
    return found.group(2) if found else None


def _registered() -> Iterator[tuple[str, Path]]:
    for d in _builtin_dirs():
        for f in sorted(d.glob("*.yaml")):
            sid = _declared_id(f)
            if sid is not None:
                yield sid, f


def builtin_specs() -> dict[str, Path]:
    """Registered specs by id: the shipped ``specs/`` folder and ``MEDVLA_SAFETY_SPEC_PATH``.

    No file is parsed: each id is read from the file's top-level ``id:`` line (in its first
    64 KiB), and only the spec asked for by id is loaded (and must declare that id).

    Example:
        >>> "electrode-implantation-v1" in builtin_specs()
        True
    """
    out: dict[str, Path] = {}
    for sid, f in _registered():
        out.setdefault(sid, f)
    return out


def _load_registered(sid: str) -> Spec | None:
    for declared, f in _registered():
        if declared == sid:
            spec = load_spec_text(read_text(f), str(f))
            if spec.id != sid:  # pragma: no cover - the id line is the document's id key
                raise SpecError([SpecIssue(f"{f} declares id {spec.id!r}, not {sid!r}", str(f))])
            return spec
    return None


def load_spec(source: str | os.PathLike[str] | Mapping[str, Any] | Spec) -> Spec:
    """Load a spec from a path, a registered id, a mapping, or pass a :class:`Spec` through.

    Args:
        source: ``specs/electrode_implantation.yaml``, ``electrode-implantation-v1``, a mapping
            of the document (with its exact numerals when it is a
            :func:`~medvla_safety.runtime.spec.document.spec_document`), or an already loaded spec.

    Raises:
        SpecError: When the spec cannot be found or is invalid.

    Example:
        >>> spec = load_spec("electrode-implantation-v1")
        >>> spec.function_names[:2]
        ('ADJUST_EXPOSURE', 'ADJUST_FOCUS')
    """
    if isinstance(source, Spec):
        return source
    if isinstance(source, Mapping):
        from medvla_safety.runtime.spec.document import split_document

        data, numerals = split_document(source)
        located = Located(data, None, numerals=numerals)
        try:
            model = SpecModel.model_validate(located.data)
        except ValidationError as err:
            raise SpecError(_issues_from_validation(err, located)) from None
        # the exact numerals (a spec_document's) reach the compiler through the Located
        return compile_spec(model, located if numerals else None)
    path = Path(source)
    if path.exists() or str(source).endswith((".yaml", ".yml")) or os.sep in str(source):
        return load_spec_text(read_text(path), str(source))
    found = _load_registered(str(source))
    if found is not None:
        return found
    registry = builtin_specs()
    near = closest(str(source), registry)
    raise SpecError(
        [
            SpecIssue(
                f"no spec file or registered spec id {str(source)!r}",
                hint=f"did you mean {near!r}?" if near else f"registered: {', '.join(registry)}",
            )
        ]
    )
