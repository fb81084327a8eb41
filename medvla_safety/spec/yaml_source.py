"""YAML loading that remembers where every value came from.

PyYAML's safe loader is used for scalars; mappings and sequences are built here so that
duplicate keys are errors (PyYAML keeps the last silently) and every value's position is
recorded by its document path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from medvla_safety.errors import SpecError, SpecIssue
from medvla_safety.expr.parse import Source

__all__ = ["Located", "load_yaml"]

PathKey = tuple[str | int, ...]
MAX_BYTES = 1 << 20


@dataclass
class Located:
    """A parsed YAML document and the position of each value in it."""

    data: Any
    file: str | None
    positions: dict[PathKey, tuple[int, int, str]] = field(default_factory=dict)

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

    Raises:
        SpecError: On a YAML syntax error, a duplicate key, or a non-mapping document.
    """
    if len(text.encode("utf-8", "replace")) > MAX_BYTES:
        raise SpecError([SpecIssue(f"spec is larger than {MAX_BYTES} bytes", file)])
    loader = yaml.SafeLoader(text)
    try:
        root = loader.get_single_node()
        if root is None:
            raise SpecError([SpecIssue("the spec is empty", file, 1, 1)])
        located = Located(None, file)
        located.data = _build(root, (), located, loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else None
        col = mark.column + 1 if mark else None
        problem = exc.problem or exc.context or "invalid YAML"
        raise SpecError([SpecIssue(f"YAML syntax error: {problem}", file, line, col)]) from None
    except yaml.YAMLError as exc:
        raise SpecError([SpecIssue(f"YAML error: {exc}", file)]) from None
    finally:
        loader.dispose()
    if not isinstance(located.data, dict):
        raise SpecError([SpecIssue("the spec must be a mapping of keys", file, 1, 1)])
    return located


def _build(node: yaml.Node, path: PathKey, out: Located, loader: yaml.SafeLoader) -> Any:
    mark = node.start_mark
    style = getattr(node, "style", None) or ""
    out.positions[path] = (mark.line + 1, mark.column + 1, style)
    if isinstance(node, yaml.MappingNode):
        result: dict[Any, Any] = {}
        loader.flatten_mapping(node)
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                key = str(key) if isinstance(key, int | float | bool) else key
            if key in result:
                km = key_node.start_mark
                raise SpecError(
                    [
                        SpecIssue(
                            f"duplicate key {key!r}",
                            out.file,
                            km.line + 1,
                            km.column + 1,
                            format_path(path),
                            "each key may appear once",
                        )
                    ]
                )
            result[key] = _build(value_node, (*path, key), out, loader)
        return result
    if isinstance(node, yaml.SequenceNode):
        return [_build(child, (*path, i), out, loader) for i, child in enumerate(node.value)]
    return loader.construct_object(node, deep=True)


def read_text(path: str | Path) -> str:
    """Read a spec file, with a clear error when it cannot be read."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_BYTES:
            raise SpecError([SpecIssue(f"spec is larger than {MAX_BYTES} bytes", str(p))])
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError([SpecIssue("spec file not found", str(p))]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError([SpecIssue(f"cannot read the spec: {exc}", str(p))]) from None
