"""A spec as a plain document that rebuilds it exactly: the one way to pass a spec around.

Workers (fuzzing, mutation analysis) and case files get a spec as a JSON-ready mapping and
load it again. ``spec.model.model_dump()`` alone loses what the YAML file wrote: it holds the
float nearest each numeral, so ``8.00000000000000000001`` would come back as 8. The document
of :func:`spec_document` carries those numerals exactly under the key ``$exact_numerals`` (no
valid spec has it) as ``[path, "p/q"]`` pairs, and :func:`~medvla_safety.runtime.spec.load_spec`
reads them back, so the rebuilt spec has the same numbers and the same sha256.

Editing such a document (mutation analysis does) goes through :func:`set_number` and
:func:`delete_at`, which keep the exact numerals in step with the values they stand for; an
entry that no longer matches its value is refused when the document is loaded, never applied
to a number it was not written for.

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> spec = load_spec("electrode-implantation-v1")
    >>> load_spec(spec_document(spec)).sha256 == spec.sha256
    True
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Final

from medvla_safety.errors import SpecError, SpecIssue
from medvla_safety.runtime.expr.numeral import MAX_DIGITS, NumeralError, check_magnitude

if TYPE_CHECKING:
    from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["EXACT_NUMERALS", "delete_at", "exact_at", "set_number", "spec_document"]

EXACT_NUMERALS: Final = "$exact_numerals"
"""The document key holding the numerals no float equals, as ``[path, "p/q"]`` pairs."""

PathKey = tuple[str | int, ...]


def spec_document(spec: Spec) -> dict[str, Any]:
    """The JSON-ready document of ``spec``, with its exact numerals: ``load_spec`` rebuilds it."""
    doc = spec.model.model_dump(mode="json", exclude_none=True)
    if spec.numerals:
        doc[EXACT_NUMERALS] = [
            [list(path), str(value)] for path, value in sorted(spec.numerals.items(), key=str)
        ]
    return doc


def _value_at(doc: Any, path: PathKey) -> tuple[bool, Any]:
    node = doc
    for part in path:
        in_dict = isinstance(node, dict) and isinstance(part, str) and part in node
        in_list = isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node)
        if not (in_dict or in_list):
            return False, None
        node = node[part]
    return True, node


def _parse_entry(entry: Any) -> tuple[PathKey, Fraction]:
    if not (isinstance(entry, list | tuple) and len(entry) == 2):
        raise ValueError("each entry must be [path, value]")
    path, text = entry
    if not isinstance(path, list | tuple) or not all(
        isinstance(p, str | int) and not isinstance(p, bool) for p in path
    ):
        raise ValueError("a path is a list of keys and indices")
    if not isinstance(text, str) or len(text) > 2 * MAX_DIGITS + 1:
        raise ValueError("the value must be a rational written 'p/q'")
    try:
        value = Fraction(text)
    except (ValueError, ZeroDivisionError):
        raise ValueError(f"{text[:40]!r} is not a rational 'p/q'") from None
    check_magnitude(value, text[:40])
    return tuple(path), value


def split_document(source: Mapping[str, Any]) -> tuple[dict[str, Any], dict[PathKey, Fraction]]:
    """The document without ``$exact_numerals``, and those numerals by path.

    Raises:
        SpecError: When an entry is malformed, or does not name a float of the document
            whose value is the float nearest it (the document was edited past it).
    """
    data = dict(source)
    raw = data.pop(EXACT_NUMERALS, None)
    if raw is None:
        return data, {}
    if not isinstance(raw, list):
        raise SpecError([SpecIssue(f"{EXACT_NUMERALS} must be a list of [path, value] pairs")])
    numerals: dict[PathKey, Fraction] = {}
    issues = []
    for i, entry in enumerate(raw):
        try:
            path, value = _parse_entry(entry)
        except (ValueError, NumeralError) as exc:
            issues.append(SpecIssue(f"{EXACT_NUMERALS}[{i}]: {exc}"))
            continue
        found, held = _value_at(data, path)
        from medvla_safety.runtime.spec.yaml_source import format_path

        where = format_path(path)
        if not found or not isinstance(held, float) or held != float(value):
            # the loader records a numeral only where the float's repr is not its value
            issues.append(
                SpecIssue(
                    f"{EXACT_NUMERALS}[{i}]: the exact numeral {value} is for {where}, which "
                    f"holds {held!r}, not the float nearest it",
                    path=where,
                    hint="edit the document with medvla_safety.runtime.spec.document.set_number",
                )
            )
            continue
        numerals[path] = value
    if issues:
        raise SpecError(issues)
    return data, numerals


def _entries(doc: dict[str, Any]) -> list[list[Any]]:
    entries = doc.get(EXACT_NUMERALS)
    return entries if isinstance(entries, list) else []


def exact_at(doc: Mapping[str, Any], path: PathKey) -> int | Fraction | None:
    """The exact number at ``path`` of a document (its exact numeral, else the value read).

    None when ``path`` holds no number.
    """
    for entry in _entries(dict(doc)):
        if tuple(entry[0]) == tuple(path):
            return Fraction(entry[1])
    found, held = _value_at(doc, path)
    if not found or isinstance(held, bool) or not isinstance(held, int | float):
        return None
    return held if isinstance(held, int) else Fraction(repr(held))


def set_number(doc: dict[str, Any], path: PathKey, value: int | Fraction) -> None:
    """Write the exact ``value`` at ``path``: the nearest float, plus its exact numeral if needed.

    An int stays an int; a rational no float equals is recorded under ``$exact_numerals``.
    """
    node: Any = doc
    for part in path[:-1]:
        node = node[part]
    kept = [e for e in _entries(doc) if tuple(e[0]) != tuple(path)]
    if isinstance(value, int):
        node[path[-1]] = value
    else:
        nearest = float(value)
        node[path[-1]] = nearest
        if Fraction(repr(nearest)) != value:  # as the loader reads floats: by their repr
            kept.append([list(path), str(value)])
    _store(doc, kept)


def delete_at(doc: dict[str, Any], path: PathKey) -> None:
    """Delete the key or list item at ``path``, keeping the exact numerals in step.

    Numerals inside the deleted value go; those after a deleted list item move up by one.
    """
    node: Any = doc
    for part in path[:-1]:
        node = node[part]
    del node[path[-1]]
    n = len(path)
    kept = []
    for p, text in _entries(doc):
        p = tuple(p)
        if p[:n] == tuple(path):
            continue
        last = path[-1]
        if (
            isinstance(last, int)
            and len(p) >= n
            and p[: n - 1] == tuple(path[:-1])
            and isinstance(p[n - 1], int)
            and p[n - 1] > last
        ):
            p = (*p[: n - 1], p[n - 1] - 1, *p[n:])
        kept.append([list(p), text])
    _store(doc, kept)


def _store(doc: dict[str, Any], entries: list[list[Any]]) -> None:
    if entries:
        doc[EXACT_NUMERALS] = copy.deepcopy(entries)
    else:
        doc.pop(EXACT_NUMERALS, None)
