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
from typing import Any

__all__ = ["canonical_json", "canonical_sha256"]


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
