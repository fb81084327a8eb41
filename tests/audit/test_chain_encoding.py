"""A record is encoded once, and its log line is exactly the canonical form of the sealed record.

``seal_line`` (what :class:`JsonlAuditLog` writes) encodes a record's fields in three groups
around ``hash`` and ``mac`` and hashes the groups joined; ``json_safe`` keeps plain items of
exact containers without a call each. Both are held here to the definitions: the line is
``canonical(seal(...))`` and ``json_safe`` is the general walk, for any record.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from medvla_safety.runtime.audit.chain import (
    GENESIS,
    canonical,
    json_safe,
    parse_record,
    record_hash,
    seal,
    seal_line,
)


def reference_json_safe(value: Any, depth: int = 0) -> Any:
    """json_safe as defined: the general walk over every value."""
    if depth > 20:
        return {"$repr": "…"}
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else {"$float": repr(value)}
    if isinstance(value, Mapping):
        return {str(k): reference_json_safe(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [reference_json_safe(v, depth + 1) for v in value]
    return {"$repr": repr(value)[:200], "$type": type(value).__name__}


class Text(str):
    pass


class Number(float):
    pass


class Thing:
    def __repr__(self) -> str:
        return "<thing>"


# keys that sort around the two the seal inserts, and the ones it replaces
KEYS = st.sampled_from(
    ["hash", "mac", "prev", "hasg", "hasi", "hash0", "mab", "mad", "mac0", "", "A", "~", "é", "seq"]
) | st.text(max_size=4)
SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(10**30), 10**30)
    | st.floats()
    | st.text(max_size=6)
    | st.builds(Text, st.text(max_size=3))
    | st.builds(Number, st.floats(allow_nan=False))
    | st.just(Thing())
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.lists(inner, max_size=3).map(tuple)
        | st.dictionaries(KEYS, inner, max_size=4)
        | st.dictionaries(st.integers(-3, 3), inner, max_size=2)
        | st.dictionaries(KEYS, inner, max_size=2).map(OrderedDict)
    ),
    max_leaves=20,
)
RECORDS = st.dictionaries(KEYS, VALUES, max_size=8)


def _deep(n: int) -> Any:
    v: Any = 1.5
    for _ in range(n):
        v = {"k": [v]}
    return v


@settings(max_examples=400, deadline=None)
@given(value=VALUES)
def test_json_safe_is_the_general_walk(value: Any) -> None:
    assert canonical(json_safe(value)) == canonical(reference_json_safe(value))


def _nested(n: int, kind: type) -> Any:
    v: Any = 1.5
    for _ in range(n):
        v = {"k": v} if kind is dict else [v]
    return v


def test_json_safe_cuts_at_the_same_depth() -> None:
    for n in (19, 20, 21, 22):
        for kind in (dict, list):
            value = _nested(n, kind)
            assert json_safe(value) == reference_json_safe(value), (n, kind)


@settings(max_examples=400, deadline=None)
@given(record=RECORDS, key=st.sampled_from([None, b"k" * 16]))
def test_the_log_line_is_the_canonical_sealed_record(
    record: dict[str, Any], key: bytes | None
) -> None:
    sealed, line = seal_line(record, "p" * 64, key)
    expected = seal(record, "p" * 64, key)
    assert sealed == expected
    assert line == (canonical(expected) + "\n").encode("ascii")
    parsed = parse_record(line[:-1])
    assert isinstance(parsed, dict) and record_hash(parsed) == parsed["hash"]


def test_a_deep_record_and_a_chain_of_them() -> None:
    prev = GENESIS
    for n in (0, 5, 19, 20, 21, 25):
        sealed, line = seal_line({"seq": n, "deep": _deep(n)}, prev)
        assert line == (canonical(seal({"seq": n, "deep": _deep(n)}, prev)) + "\n").encode()
        prev = sealed["hash"]
