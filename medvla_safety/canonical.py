r"""One canonical JSON form, and its sha256: the spec hash, certificates and the audit log.

The form is ``json.dumps`` with sorted keys, no whitespace, ASCII only and no NaN or
infinity, so the same value always gives the same text and the same hash, whatever the
platform or the order the keys were built in.

Example:
    >>> canonical_json({"b": 1, "a": "µ"})
    '{"a":"\\u00b5","b":1}'
    >>> canonical_sha256({"a": 1, "b": [2]}) == canonical_sha256({"b": [2], "a": 1})
    True
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

__all__ = ["canonical_json", "canonical_sha256", "sha256_file", "stable_settings"]


def canonical_json(value: Any) -> str:
    """The canonical JSON text of ``value`` (sorted keys, no spaces, ASCII, finite numbers).

    Raises:
        ValueError: For NaN or infinity (they have no JSON form).
        TypeError: For a value JSON cannot hold.
    """
    return json.dumps(
        value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    )


def canonical_sha256(value: Any) -> str:
    """sha256 (hex) of :func:`canonical_json` of ``value``."""
    return hashlib.sha256(canonical_json(value).encode("ascii")).hexdigest()


def stable_settings(
    config: Any, *, exclude: Iterable[str] = (), later: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """A dataclass's fields as a dict, for a key that options added later do not change.

    Fields in ``exclude`` are left out, and so is every field of ``later`` that still holds
    the value ``later`` gives it (the option's default, what runs made before the option
    existed had): a key built from the result stays what it was for those runs.

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class C:
        ...     data: str
        ...     out: str = "o"
        ...     readout: bool = False
        >>> stable_settings(C("d"), exclude=("out",), later={"readout": False})
        {'data': 'd'}
        >>> stable_settings(C("d", readout=True), exclude=("out",), later={"readout": False})
        {'data': 'd', 'readout': True}
    """
    skip, defaults = set(exclude), dict(later or {})
    return {
        k: v
        for k, v in asdict(config).items()
        if k not in skip and not (k in defaults and v == defaults[k])
    }


def sha256_file(path: str | Path) -> str:
    """The sha256 of a file's bytes (read in chunks): model weights, shards, evidence files."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
