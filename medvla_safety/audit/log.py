"""The append-only, hash-chained audit log.

Each record is one JSON line holding the hash of the record before it (``prev``) and its own
hash (``hash``, sha256 of the canonical JSON of the record without ``hash``). A record is
written and flushed (optionally fsynced) before the decision it describes is returned, so
nothing executes unrecorded.
"""

from __future__ import annotations

import json
import math
import os
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any, Protocol, runtime_checkable

from medvla_safety.canonical import canonical_json, canonical_sha256
from medvla_safety.errors import AuditError

__all__ = [
    "GENESIS",
    "AuditSink",
    "JsonlAuditLog",
    "MemoryAuditSink",
    "canonical",
    "json_safe",
    "record_hash",
    "seal",
]

GENESIS = "0" * 64
"""The ``prev`` of the first record."""


def json_safe(value: Any, depth: int = 0) -> Any:
    """A JSON-ready copy of ``value``: non-finite floats and foreign objects become tagged text.

    Example:
        >>> json_safe({"x": float("nan"), "y": (1, 2)})
        {'x': {'$float': 'nan'}, 'y': [1, 2]}
    """
    if depth > 20:
        return {"$repr": "…"}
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
    """sha256 of the canonical record without its ``hash`` field."""
    return canonical_sha256({k: v for k, v in record.items() if k != "hash"})


def seal(record: Mapping[str, Any], prev: str) -> dict[str, Any]:
    """``record`` chained after ``prev``: with ``prev`` and ``hash`` set."""
    out = dict(json_safe(record))
    out["prev"] = prev
    out["hash"] = record_hash(out)
    return out


@runtime_checkable
class AuditSink(Protocol):
    """Where the gate writes its records. ``append`` must be durable when it returns."""

    @property
    def last_sequence(self) -> int:
        """The sequence number of the last record (0 for an empty log)."""
        ...

    def append(self, record: Mapping[str, Any]) -> str:
        """Chain, write and flush ``record``; return its hash. Raise on failure."""
        ...

    def close(self) -> None:
        """Flush and release the sink."""
        ...


class MemoryAuditSink:
    """An in-memory, hash-chained sink for tests and benchmarks.

    Example:
        >>> sink = MemoryAuditSink()
        >>> h = sink.append({"seq": 1, "kind": "note"})
        >>> sink.records[0]["prev"] == GENESIS
        True
    """

    def __init__(self) -> None:
        self.records: list[dict[str, Any]] = []
        self._lock = threading.Lock()

    @property
    def last_sequence(self) -> int:
        """The sequence number of the last record (0 when empty)."""
        return int(self.records[-1].get("seq", 0)) if self.records else 0

    def append(self, record: Mapping[str, Any]) -> str:
        """Chain and keep ``record``."""
        with self._lock:
            prev = self.records[-1]["hash"] if self.records else GENESIS
            sealed = seal(record, prev)
            self.records.append(sealed)
            return str(sealed["hash"])

    def close(self) -> None:
        """Nothing to release."""

    def lines(self) -> list[str]:
        """The records as JSONL lines, as a file sink would write them."""
        return [canonical(r) for r in self.records]


class JsonlAuditLog:
    """An append-only JSONL audit log on disk.

    Opening an existing log continues its chain after checking that its last record is whole
    and intact; a torn or altered tail is refused (run ``medvla-safety audit verify``).

    Args:
        path: The log file (created with its folder if missing).
        fsync: Also ``fsync`` after each record (slower; survives power loss).

    Example:
        >>> import tempfile, pathlib
        >>> log = JsonlAuditLog(pathlib.Path(tempfile.mkdtemp()) / "audit.jsonl")
        >>> _ = log.append({"seq": 1, "kind": "note"})
        >>> log.last_sequence
        1
        >>> log.close()
    """

    def __init__(self, path: str | os.PathLike[str], *, fsync: bool = False) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self._lock = threading.Lock()
        self._prev = GENESIS
        self._last_seq = 0
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.exists() and self.path.stat().st_size > 0:
                self._resume()
            self._fh: IO[str] | None = open(self.path, "a", encoding="ascii", newline="\n")  # noqa: SIM115
        except OSError as exc:
            raise AuditError(f"cannot open audit log {self.path}: {exc}") from None

    def _resume(self) -> None:
        with open(self.path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - (1 << 20)))
            tail = fh.read()
        if not tail.endswith(b"\n"):
            raise AuditError(
                f"audit log {self.path} ends with a torn record (no final newline); "
                "run 'medvla-safety audit verify' before appending"
            )
        last_line = tail.rstrip(b"\n").rsplit(b"\n", 1)[-1]
        try:
            last = json.loads(last_line)
        except ValueError:
            raise AuditError(f"audit log {self.path} ends with an unreadable record") from None
        if not isinstance(last, dict) or record_hash(last) != last.get("hash"):
            raise AuditError(f"the last record of audit log {self.path} was altered")
        self._prev = str(last["hash"])
        self._last_seq = int(last.get("seq", 0))

    @property
    def last_sequence(self) -> int:
        """The sequence number of the last record (0 for a new log)."""
        return self._last_seq

    def append(self, record: Mapping[str, Any]) -> str:
        """Chain, write and flush ``record`` (and fsync when asked); return its hash.

        Raises:
            AuditError: When the record cannot be written; nothing may execute then.
        """
        with self._lock:
            if self._fh is None:
                raise AuditError(f"audit log {self.path} is closed")
            sealed = seal(record, self._prev)
            line = canonical(sealed) + "\n"
            try:
                self._fh.write(line)
                self._fh.flush()
                if self.fsync:
                    os.fsync(self._fh.fileno())
            except (OSError, ValueError) as exc:
                raise AuditError(f"cannot write audit log {self.path}: {exc}") from None
            self._prev = str(sealed["hash"])
            self._last_seq = int(sealed.get("seq", self._last_seq))
            return self._prev

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        with self._lock:
            if self._fh is not None:
                try:
                    self._fh.flush()
                finally:
                    self._fh.close()
                    self._fh = None

    def __enter__(self) -> JsonlAuditLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
