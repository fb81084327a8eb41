"""YAML loading that remembers where every value came from.

PyYAML's safe loader is used for scalars; mappings and sequences are built here so that
duplicate keys are errors (PyYAML keeps the last silently) and every value's position is
recorded by its document path.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, Final

import yaml

from medvla_safety.errors import SpecError, SpecIssue
from medvla_safety.runtime.expr.numeral import (
    MAX_DIGITS,
    NumeralError,
    check_magnitude,
    exact_numeral,
)
from medvla_safety.runtime.expr.parse import Source

__all__ = ["MAX_ALIAS_VALUES", "MAX_BYTES", "Located", "load_yaml", "read_text"]

PathKey = tuple[str | int, ...]
MAX_BYTES: Final = 1 << 20
"""The largest spec document read, in bytes."""

MAX_ALIAS_VALUES: Final = 10_000
"""The most values the expansion of YAML aliases may build (a billion-laughs guard)."""


@dataclass
class Located:
    """A parsed YAML document and the position of each value in it."""

    data: Any
    file: str | None
    positions: dict[PathKey, tuple[int, int, str]] = field(default_factory=dict)
    numerals: dict[PathKey, Fraction] = field(default_factory=dict)
    """Numbers whose written value no float's shortest form equals (``8.00000000000000000001``),
    exactly, by document path; the data holds the nearest float."""

    def where(self, path: PathKey) -> tuple[int | None, int | None]:
        """(line, column), 1-based, of the value at ``path`` or its nearest ancestor."""
        for n in range(len(path), -1, -1):
            pos = self.positions.get(tuple(path[:n]))
            if pos is not None:
                return pos[0], pos[1]
        return None, None

    def issue(self, message: str, path: PathKey, hint: str | None = None) -> SpecIssue:
        """A :class:`SpecIssue` located at ``path``."""
        line, column = self.where(path)
        return SpecIssue(message, self.file, line, column, format_path(path), hint)

    def source(self, text: str, path: PathKey) -> Source:
        """An expression :class:`Source` for the string at ``path``."""
        pos = self.positions.get(tuple(path))
        if pos is None:
            line, column = self.where(path)
            return Source(text, self.file, line, column, format_path(path))
        line, column, style = pos
        if style in ("'", '"'):
            column += 1
        elif style in ("|", ">"):
            line, column = line + 1, None  # block scalar: the text starts on the next line
        return Source(text, self.file, line, column, format_path(path))


def format_path(path: PathKey) -> str:
    """``('functions', 'INSERT', 'requires', 0)`` → ``functions.INSERT.requires[0]``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def load_yaml(text: str, file: str | None = None) -> Located:
    """Parse YAML text into plain data with positions.

    Numerals are read from their source text
    (:func:`~medvla_safety.runtime.expr.numeral.exact_numeral`):
    a float scalar whose written value no float equals is recorded exactly in
    :attr:`Located.numerals`. Alias expansion is bounded by :data:`MAX_ALIAS_VALUES`.

    Raises:
        SpecError: On a YAML syntax error, a duplicate key, a key that is not a plain scalar,
            a merge key, an infinite, NaN or out-of-range number, alias expansion beyond its
            limit, nesting deeper than the reader can follow, a document beyond
            :data:`MAX_BYTES`, or a non-mapping document.
    """
    if len(text) > MAX_BYTES or len(text.encode("utf-8", "replace")) > MAX_BYTES:
        raise SpecError([SpecIssue(f"spec is larger than {MAX_BYTES} bytes", file)])
    loader = yaml.SafeLoader(text)
    try:
        root = loader.get_single_node()
        if root is None:
            raise SpecError([SpecIssue("the spec is empty", file, 1, 1)])
        located = Located(None, file)
        located.data = _Builder(located, loader).build(root, (), aliased=False)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else None
        col = mark.column + 1 if mark else None
        problem = exc.problem or exc.context or "invalid YAML"
        raise SpecError([SpecIssue(f"YAML syntax error: {problem}", file, line, col)]) from None
    except yaml.YAMLError as exc:
        raise SpecError([SpecIssue(f"YAML error: {exc}", file)]) from None
    except RecursionError:
        raise SpecError(
            [SpecIssue("the spec is nested too deeply to read", file, hint="flatten it")]
        ) from None
    finally:
        loader.dispose()
    if not isinstance(located.data, dict):
        raise SpecError([SpecIssue("the spec must be a mapping of keys", file, 1, 1)])
    return located


_FLOAT: Final = "tag:yaml.org,2002:float"
_INT: Final = "tag:yaml.org,2002:int"
_MERGE: Final = "tag:yaml.org,2002:merge"


class _Builder:
    """Builds plain data from the node graph, recording positions and exact numerals.

    A node reached a second time is an alias being expanded; every value built inside such an
    expansion counts against :data:`MAX_ALIAS_VALUES`, so a small document of nested aliases
    cannot expand into an exponential amount of data (and a recursive alias stops too).
    """

    def __init__(self, out: Located, loader: yaml.SafeLoader) -> None:
        self.out = out
        self.loader = loader
        self.seen: set[int] = set()
        self.open: set[int] = set()  # the collections being built (a cycle is an error)
        self.alias_values = 0

    def fail(self, message: str, node: yaml.Node, path: PathKey, hint: str | None = None) -> None:
        mark = node.start_mark
        raise SpecError(
            [
                SpecIssue(
                    message, self.out.file, mark.line + 1, mark.column + 1, format_path(path), hint
                )
            ]
        )

    def build(self, node: yaml.Node, path: PathKey, *, aliased: bool) -> Any:
        if id(node) in self.open:
            self.fail("a recursive alias (a value that contains itself)", node, path)
        aliased = aliased or id(node) in self.seen
        self.seen.add(id(node))
        if aliased:
            self.alias_values += 1
            if self.alias_values > MAX_ALIAS_VALUES:
                self.fail(
                    f"alias expansion exceeds {MAX_ALIAS_VALUES} values",
                    node,
                    path,
                    "write the repeated part out, or use fewer nested aliases",
                )
        mark = node.start_mark
        style = getattr(node, "style", None) or ""
        self.out.positions[path] = (mark.line + 1, mark.column + 1, style)
        if isinstance(node, yaml.ScalarNode):
            return self.scalar(node, path)
        self.open.add(id(node))
        try:
            if isinstance(node, yaml.MappingNode):
                return self.mapping(node, path, aliased)
            return [
                self.build(child, (*path, i), aliased=aliased) for i, child in enumerate(node.value)
            ]
        finally:
            self.open.discard(id(node))

    def mapping(self, node: yaml.MappingNode, path: PathKey, aliased: bool) -> dict[str, Any]:
        result: dict[str, Any] = {}
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE:
                self.fail(
                    "merge keys ('<<') are not supported", key_node, path, "write the keys out"
                )
            if not isinstance(key_node, yaml.ScalarNode):
                self.fail("a key must be a plain name, not a list or mapping", key_node, path)
            key = key_node.value if key_node.tag in (_FLOAT, _INT) else self.scalar(key_node, path)
            if not isinstance(key, str):
                key = str(key)
            if key in result:
                self.fail(f"duplicate key {key!r}", key_node, path, "each key may appear once")
            result[key] = self.build(value_node, (*path, key), aliased=aliased)
        return result

    def scalar(self, node: yaml.Node, path: PathKey) -> Any:
        if node.tag in (_FLOAT, _INT):
            text = str(node.value)
            try:
                if node.tag == _INT and not re.fullmatch(r"[-+]?[0-9_]+", text):
                    # binary, octal, hex or sexagesimal: PyYAML reads them exactly
                    if len(text) > MAX_DIGITS:
                        raise NumeralError(f"{text[:20]}… has more than {MAX_DIGITS} digits")
                    value = check_magnitude(self.loader.construct_object(node), text)
                else:
                    value = exact_numeral(text)
            except (NumeralError, ValueError) as exc:
                self.fail(f"{exc}", node, path, "numbers must be finite decimals within ±1.8e308")
            if node.tag == _INT:
                return int(value)
            if not isinstance(value, Fraction):
                value = Fraction(value)
            nearest = float(value)
            if Fraction(repr(nearest)) != value:
                self.out.numerals[path] = value
            return nearest
        return self.loader.construct_object(node, deep=True)


def read_text(path: str | Path) -> str:
    """Read a spec file (at most :data:`MAX_BYTES`), with a clear error when it cannot be read."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
        if len(raw) > MAX_BYTES:
            raise SpecError([SpecIssue(f"spec is larger than {MAX_BYTES} bytes", str(p))])
        return raw.decode("utf-8")
    except FileNotFoundError:
        raise SpecError([SpecIssue("spec file not found", str(p))]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError([SpecIssue(f"cannot read the spec: {exc}", str(p))]) from None
