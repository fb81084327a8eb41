"""The hash chain: each audit record in its canonical JSON form, hashed, chained and signed.

Each record is one JSON line, in exactly its canonical form, holding the hash of the record
before it (``prev``) and its own hash (``hash``, sha256 of the canonical JSON of the record
without ``hash`` and ``mac``). With a key, each record also carries ``mac``, an HMAC-SHA256 of
its hash. :func:`seal` chains a record; :func:`parse_record` reads one line back, refusing
anything that is not exactly a record's canonical form.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Final

from medvla_safety.canonical import canonical_json, canonical_sha256
from medvla_safety.errors import AuditError

__all__ = [
    "GENESIS",
    "MIN_KEY_BYTES",
    "EncodedRecord",
    "canonical",
    "check_key",
    "json_safe",
    "parse_record",
    "read_key",
    "record_hash",
    "record_mac",
    "seal",
    "seal_line",
    "value_json",
]

GENESIS = "0" * 64
"""The ``prev`` of the first record."""


_PLAIN: Final = frozenset({str, int, bool, type(None)})


def json_safe(value: Any, depth: int = 0) -> Any:
    """A JSON-ready copy of ``value``: non-finite floats and foreign objects become tagged text.

    Example:
        >>> json_safe({"x": float("nan"), "y": (1, 2)})
        {'x': {'$float': 'nan'}, 'y': [1, 2]}
    """
    if depth > 20:
        return {"$repr": "…"}
    t = type(value)
    if t in _PLAIN:
        return value
    if t is float:
        return value if math.isfinite(value) else {"$float": repr(value)}
    if depth < 20:  # exact containers: their plain items are kept without a call each
        if t is dict:
            out = {}
            for k, v in value.items():
                name = k if type(k) is str else str(k)
                tv = type(v)
                if tv in _PLAIN or (tv is float and math.isfinite(v)):
                    out[name] = v
                else:
                    out[name] = json_safe(v, depth + 1)
            return out
        if t is list or t is tuple:
            return [
                v
                if type(v) in _PLAIN or (type(v) is float and math.isfinite(v))
                else json_safe(v, depth + 1)
                for v in value
            ]
    return _json_safe_any(value, depth)


def _json_safe_any(value: Any, depth: int) -> Any:
    """:func:`json_safe` for any value (subclasses, other mappings and sequences)."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else {"$float": repr(value)}
    if isinstance(value, Mapping):
        return {str(k): json_safe(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v, depth + 1) for v in value]
    return {"$repr": repr(value)[:200], "$type": type(value).__name__}


def canonical(record: Mapping[str, Any]) -> str:
    """The canonical JSON text of a record (:mod:`medvla_safety.canonical`)."""
    return canonical_json(record)


def record_hash(record: Mapping[str, Any]) -> str:
    """sha256 of the canonical record without its ``hash`` and ``mac`` fields."""
    return canonical_sha256({k: v for k, v in record.items() if k not in ("hash", "mac")})


_MAC_CONTEXT: Final = b"medvla-safety audit record v1\0"
MIN_KEY_BYTES: Final = 16


def record_mac(key: bytes, record_hash_hex: str) -> str:
    """The HMAC-SHA256 (hex) under ``key`` of a record's hash.

    The hash covers the record and, through ``prev``, every record before it, so the MAC of
    the last record signs the whole log up to it.
    """
    return hmac.new(key, _MAC_CONTEXT + record_hash_hex.encode("ascii"), "sha256").hexdigest()


def seal(record: Mapping[str, Any], prev: str, key: bytes | None = None) -> dict[str, Any]:
    """``record`` chained after ``prev``: ``prev`` and ``hash`` set, and ``mac`` with a key."""
    out = dict(json_safe(record))
    out.pop("mac", None)
    out["prev"] = prev
    out["hash"] = record_hash(out)
    if key is not None:
        out["mac"] = record_mac(key, out["hash"])
    return out


def _encoder() -> Callable[[dict[str, Any]], str]:
    """canonical_json's encoding of an acyclic dict, its C encoder built once."""
    enc = json.JSONEncoder(
        sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    )
    c_make = getattr(json.encoder, "c_make_encoder", None)
    if c_make is None:  # pragma: no cover - CPython has the C encoder
        return enc.encode
    # what JSONEncoder.iterencode builds on every call (less the cycle check: a json_safe
    # copy is a fresh tree), so the same text
    one = c_make(
        None, enc.default, json.encoder.encode_basestring_ascii, None, ":", ",", True, False, False
    )
    join = "".join

    def encode(value: dict[str, Any]) -> str:
        return join(one(value, 0))

    return encode


_ENCODE = _encoder()
_ESC: Final = json.encoder.encode_basestring_ascii
_FLOAT_REPR: Final = float.__repr__
_INT_REPR: Final = int.__repr__


def value_json(value: Any) -> str:
    r"""The canonical JSON text of one JSON-safe value (a :func:`json_safe` result).

    Example:
        >>> value_json({"b": [1.5, None], "a": "é"})
        '{"a":"\\u00e9","b":[1.5,null]}'
    """
    t = type(value)
    if t is str:
        return str(_ESC(value))
    if t is int:
        return _INT_REPR(value)
    if t is float and math.isfinite(value):
        return _FLOAT_REPR(value)
    if value is None:
        return "null"
    if t is bool:
        return "true" if value else "false"
    return _ENCODE(value)  # a container (or anything else, refused as the encoder refuses it)


class EncodedRecord(dict[str, Any]):
    """A JSON-safe record with its canonical encoding attached, for the seal to reuse.

    ``groups`` are the record's ``"key":value`` pairs (canonical JSON, comma-joined) in the
    four groups the seal puts its own fields between: keys sorting before ``hash``, between
    ``hash`` and ``mac``, between ``mac`` and ``prev``, after ``prev``. The record holds none
    of those three keys. Any change to the record drops ``groups`` (the seal then encodes the
    record whole); its values are fresh objects no one else holds (see
    :func:`~medvla_safety.runtime.audit.records.decision_entry`).
    """

    __slots__ = ("groups",)

    def __init__(self, fields: Mapping[str, Any], groups: tuple[str, str, str, str]) -> None:
        super().__init__(fields)
        self.groups: tuple[str, str, str, str] | None = groups

    def __setitem__(self, key: str, value: Any) -> None:
        self.groups = None
        super().__setitem__(key, value)

    def __delitem__(self, key: str) -> None:
        self.groups = None
        super().__delitem__(key)

    def __ior__(self, other: Any) -> EncodedRecord:  # type: ignore[override,misc]
        self.groups = None
        super().update(other)
        return self

    def pop(self, *args: Any) -> Any:
        """``dict.pop`` (the encoding is dropped)."""
        self.groups = None
        return super().pop(*args)

    def popitem(self) -> tuple[str, Any]:
        """``dict.popitem`` (the encoding is dropped)."""
        self.groups = None
        return super().popitem()

    def clear(self) -> None:
        """``dict.clear`` (the encoding is dropped)."""
        self.groups = None
        super().clear()

    def update(self, *args: Any, **kwargs: Any) -> None:
        """``dict.update`` (the encoding is dropped)."""
        self.groups = None
        super().update(*args, **kwargs)

    def setdefault(self, key: str, default: Any = None) -> Any:
        """``dict.setdefault`` (the encoding is dropped)."""
        self.groups = None
        return super().setdefault(key, default)


def seal_line(
    record: Mapping[str, Any], prev: str, key: bytes | None = None
) -> tuple[dict[str, Any], bytes]:
    r"""``seal(record, prev, key)`` and its log line (canonical JSON + newline), encoded once.

    The record's fields are encoded in three groups: those sorting before ``hash``, those
    between ``hash`` and ``mac``, and those after; the hash is of the groups joined, and the
    line is the same groups with ``hash`` and ``mac`` in their sorted places, so it is exactly
    ``canonical(seal(record, prev, key))``.

    Example:
        >>> sealed, line = seal_line({"seq": 1, "kind": "note"}, GENESIS)
        >>> line == (canonical(seal({"seq": 1, "kind": "note"}, GENESIS)) + "\n").encode()
        True
    """
    if type(record) is EncodedRecord and record.groups is not None and type(prev) is str:
        # encoded already (JSON-safe, no hash/mac/prev): only prev is new
        out = dict(record)
        out["prev"] = prev
        before, between, high1, high2 = record.groups
        after = ",".join(p for p in (high1, '"prev":' + _ESC(prev), high2) if p)
        return _sealed(out, before, between, after, key)
    out = dict(json_safe(record))
    out.pop("mac", None)
    out.pop("hash", None)
    out["prev"] = prev
    if not all(type(k) is str for k in out):  # a key from a str subclass's __str__
        sealed = seal(record, prev, key)
        return sealed, (canonical(sealed) + "\n").encode("ascii")
    low: dict[str, Any] = {}
    mid: dict[str, Any] = {}
    high: dict[str, Any] = {}
    for k, v in out.items():
        (low if k < "hash" else mid if k < "mac" else high)[k] = v
    before, between, after = _ENCODE(low)[1:-1], _ENCODE(mid)[1:-1], _ENCODE(high)[1:-1]
    return _sealed(out, before, between, after, key)


def _sealed(
    out: dict[str, Any], before: str, between: str, after: str, key: bytes | None
) -> tuple[dict[str, Any], bytes]:
    """The seal of ``out`` (prev set) from its groups' encodings: ``hash``, ``mac``, the line."""
    body = "{" + ",".join(p for p in (before, between, after) if p) + "}"
    digest = hashlib.sha256(body.encode("ascii")).hexdigest()
    out["hash"] = digest
    parts = [before, f'"hash":"{digest}"', between]
    if key is not None:
        out["mac"] = mac = record_mac(key, digest)
        parts.append(f'"mac":"{mac}"')
    parts.append(after)
    return out, ("{" + ",".join(p for p in parts if p) + "}\n").encode("ascii")


def check_key(key: object) -> bytes | None:
    """``key`` when it is a usable audit key (bytes, at least 16), None for None, else raise."""
    if key is None:
        return None
    if not isinstance(key, bytes) or len(key) < MIN_KEY_BYTES:
        raise AuditError(f"an audit key must be bytes, at least {MIN_KEY_BYTES} of them")
    return key


def read_key(path: str | os.PathLike[str]) -> bytes:
    """Read an audit key from a file: its bytes, less one trailing newline.

    Raises:
        AuditError: The file cannot be read or holds fewer than 16 bytes.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise AuditError(f"cannot read the audit key {path}: {exc}") from None
    key = data[:-1] if data.endswith(b"\n") else data
    checked = check_key(key)
    assert checked is not None
    return checked


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def _no_constant(token: str) -> Any:
    raise ValueError(f"{token} is not JSON")


def parse_record(line: bytes) -> dict[str, Any] | str:
    """The record a log line (without its newline) holds, or why it is not one.

    A line is a record only when it is exactly the canonical form of a JSON object holding
    ``prev`` and ``hash``: duplicate keys, other escapes or spacing, NaN are refused.

    Example:
        >>> parse_record(b'{"hash":"h","prev":"p"}')
        {'hash': 'h', 'prev': 'p'}
        >>> parse_record(b'{"prev":"p", "hash":"h"}')
        'not in canonical form (sorted keys, no spaces, ASCII escapes)'
    """
    try:
        rec = json.loads(line, object_pairs_hook=_unique_keys, parse_constant=_no_constant)
    except RecursionError:
        return "not valid JSON (nested too deeply)"
    except ValueError as exc:
        msg = str(exc)
        return msg if msg.startswith("duplicate key") else "not valid JSON"
    if not isinstance(rec, dict) or "hash" not in rec or "prev" not in rec:
        return "not an audit record (no hash/prev)"
    try:
        again = canonical(rec).encode("ascii")
    except ValueError:
        again = b""
    if again != line:
        return "not in canonical form (sorted keys, no spaces, ASCII escapes)"
    return rec
