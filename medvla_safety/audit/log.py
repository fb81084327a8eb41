"""The append-only, hash-chained audit log.

Each record is one JSON line, in exactly its canonical form, holding the hash of the record
before it (``prev``) and its own hash (``hash``, sha256 of the canonical JSON of the record
without ``hash`` and ``mac``). With a key, each record also carries ``mac``, an HMAC-SHA256 of
its hash, and the log writes signed checkpoints (on closing, and every N records or T seconds
when asked), so that a re-hashed forgery or a truncated log is detected by whoever holds the
key. A record is written whole, with one
``os.write`` on an ``O_APPEND`` descriptor (optionally fsynced), before the decision it
describes is returned, so nothing executes unrecorded; a failed write is truncated away and
never surfaces later. A torn last record (a crash during a write) is never cut off silently:
the log refuses to open, and :func:`repair_log` (``medvla-safety audit repair``) cuts it and
records the cut in the chain.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import hmac
import json
import math
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Protocol, runtime_checkable

from medvla_safety.audit.records import RECORD_VERSION
from medvla_safety.canonical import canonical_json, canonical_sha256
from medvla_safety.errors import AuditError

__all__ = [
    "GENESIS",
    "AuditSink",
    "JsonlAuditLog",
    "MemoryAuditSink",
    "Repair",
    "canonical",
    "json_safe",
    "parse_record",
    "read_key",
    "record_hash",
    "record_mac",
    "repair_log",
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


def _check_key(key: object) -> bytes | None:
    if key is None:
        return None
    if not isinstance(key, bytes) or len(key) < MIN_KEY_BYTES:
        raise AuditError(f"an audit key must be bytes, at least {MIN_KEY_BYTES} of them")
    return key


def _check_checkpoints(
    key: bytes | None, every: object, interval: object
) -> tuple[int | None, float | None]:
    if (every is not None or interval is not None) and key is None:
        raise AuditError("periodic checkpoints are signed: they need the log's key")
    if every is not None and (type(every) is not int or every <= 0):
        raise AuditError("checkpoint_every must be a positive int")
    if interval is None:
        return every, None
    if not isinstance(interval, int | float) or type(interval) is bool:
        raise AuditError("checkpoint_interval_s must be a number of seconds")
    if not math.isfinite(interval) or interval <= 0:
        raise AuditError("checkpoint_interval_s must be a finite number of seconds > 0")
    return every, float(interval)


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
    checked = _check_key(key)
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
    """An append-only JSONL audit log on disk, with exactly one writer.

    Opening an existing log continues its chain after checking that its last record is whole,
    canonical and intact (however long it is); a torn or altered tail is refused (run
    ``medvla-safety audit verify``). The log is locked (``fcntl.flock``) while open: a second
    writer, in this process or another, is refused.

    Each record is written with one ``os.write``; if the write fails or is short, or the fsync
    fails, the file is truncated back to the last whole record and the log refuses to write
    until it is healthy again: the next ``append`` first checks that the file still ends at
    that record, then writes an ``unrecorded`` record naming the sequence numbers that were
    lost (so the chain and the sequence have no silent gap), then the new record.

    Args:
        path: The log file (created with its folder if missing).
        fsync: Also ``fsync`` after each record (slower; survives power loss).
        key: Sign the log (at least 16 bytes, e.g. from :func:`read_key`): an HMAC on every
            record and a signed checkpoint when the log is closed.
        checkpoint_every: With a key: also write a signed checkpoint on opening and after every
            this many records, so a crash leaves at most that many records after the last
            checkpoint.
        checkpoint_interval_s: With a key: also write one after the first record written at
            least this many seconds after the last checkpoint (checked when a record is
            written; call :meth:`checkpoint` to sign an idle log).

    Raises:
        AuditError: The log cannot be opened, is locked by another writer, its tail is torn
            (run :func:`repair_log`), altered or signed with another key, or the checkpoint
            settings are bad (not positive, or without a key).

    Example:
        >>> import tempfile, pathlib
        >>> log = JsonlAuditLog(pathlib.Path(tempfile.mkdtemp()) / "audit.jsonl")
        >>> _ = log.append({"seq": 1, "kind": "note"})
        >>> log.last_sequence
        1
        >>> log.close()
    """

    _fd: int = -1

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        fsync: bool = False,
        key: bytes | None = None,
        checkpoint_every: int | None = None,
        checkpoint_interval_s: float | None = None,
    ) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self._key = _check_key(key)
        self._every, self._interval = _check_checkpoints(
            self._key, checkpoint_every, checkpoint_interval_s
        )
        self._since = 0  # records written since the last checkpoint (or since opening)
        self._checkpoint_at = time.monotonic()
        self._lock = threading.Lock()
        self._prev = GENESIS
        self._last_seq = 0
        self._size = 0  # bytes of whole records: where the file must end
        self._broken: str | None = None  # why writing is refused, after a failed write
        self._lost: list[int] = []  # sequence numbers of records that failed to be written
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise AuditError(f"cannot open audit log {self.path}: {exc}") from None
        fd = _open_locked(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
        try:
            self._size = os.fstat(fd).st_size
            if self._size > 0:
                self._resume()
        except OSError as exc:
            os.close(fd)
            raise AuditError(f"cannot open audit log {self.path}: {exc}") from None
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        if self._every is not None or self._interval is not None:
            try:  # a periodic writer signs where it starts, so its window starts here too
                self._checkpoint("open")
            except AuditError:
                self._fd = -1
                os.close(fd)
                raise

    def _resume(self) -> None:
        last_line = _last_line(self.path, self._size)
        last = parse_record(last_line)
        if isinstance(last, str):
            raise AuditError(
                f"audit log {self.path} ends with an unreadable record ({last}); "
                "run 'medvla-safety audit verify'"
            )
        if record_hash(last) != last.get("hash"):
            raise AuditError(f"the last record of audit log {self.path} was altered")
        if self._key is not None and last.get("mac") != record_mac(self._key, last["hash"]):
            raise AuditError(
                f"the last record of audit log {self.path} is not signed with this key "
                "(written without a key, with another key, or forged)"
            )
        if self._key is None and "mac" in last:
            raise AuditError(f"audit log {self.path} is signed: open it with its key")
        self._prev = str(last["hash"])
        seq = last.get("seq", last.get("last_seq", 0))
        self._last_seq = seq if isinstance(seq, int) and not isinstance(seq, bool) else 0

    @property
    def last_sequence(self) -> int:
        """The sequence number of the last record (0 for a new log)."""
        return self._last_seq

    @property
    def head(self) -> str:
        """The hash of the last record: keep it elsewhere to check with ``audit verify --head``."""
        return self._prev

    @property
    def healthy(self) -> bool:
        """False after a failed write, until a later write finds the file whole again."""
        return self._broken is None

    def append(self, record: Mapping[str, Any]) -> str:
        """Chain and write ``record`` whole (fsynced when asked); return its hash.

        Raises:
            AuditError: When the record cannot be written (nothing of it stays in the file),
                or the log is closed or still unhealthy after an earlier failure; nothing may
                execute then.
        """
        with self._lock:
            if self._fd < 0:
                raise AuditError(f"audit log {self.path} is closed")
            seq = record.get("seq")
            try:
                if self._broken is not None:
                    self._heal()
                self._write(record)
            except AuditError:
                if isinstance(seq, int) and not isinstance(seq, bool):
                    self._lost.append(seq)
                raise
            written = self._prev
            self._since += 1
            if self._due():
                # the record is written (and returned); a failed checkpoint leaves the log
                # unhealthy, so the next append heals it first or refuses
                with contextlib.suppress(AuditError):
                    self._checkpoint("periodic")
            return written

    def _due(self) -> bool:
        if self._every is not None and self._since >= self._every:
            return True
        return (
            self._interval is not None
            and self._since > 0
            and time.monotonic() - self._checkpoint_at >= self._interval
        )

    def _checkpoint(self, event: str) -> None:
        record: dict[str, Any] = {"v": RECORD_VERSION, "kind": "checkpoint", "event": event}
        record |= {"last_seq": self._last_seq, "time": time.time()}
        if self._every is not None:
            record["every"] = self._every
        if self._interval is not None:
            record["interval_s"] = self._interval
        self._write(record)
        self._since = 0
        self._checkpoint_at = time.monotonic()

    def checkpoint(self) -> None:
        """Write a signed checkpoint now (a keyed log only; e.g. from a timer when idle).

        Raises:
            AuditError: The log has no key, is closed, or the checkpoint cannot be written.
        """
        with self._lock:
            if self._key is None:
                raise AuditError("only a signed log (with a key) has checkpoints")
            if self._fd < 0:
                raise AuditError(f"audit log {self.path} is closed")
            if self._broken is not None:
                self._heal()
            self._checkpoint("periodic")

    def _write(self, record: Mapping[str, Any]) -> None:
        """Write one sealed record whole, or leave the file as it was and raise."""
        sealed = seal(record, self._prev, self._key)
        data = (canonical(sealed) + "\n").encode("ascii")
        try:
            n = os.write(self._fd, data)
            if n != len(data):
                raise OSError(f"short write: {n} of {len(data)} bytes (disk full?)")
            if self.fsync:
                os.fsync(self._fd)
        except OSError as exc:
            self._broken = f"{type(exc).__name__}: {exc}"
            self._truncate_back()
            raise AuditError(
                f"cannot write audit log {self.path}: {exc}; the record was not written and "
                "the log refuses to write until it is healthy"
            ) from None
        self._size += len(data)
        self._prev = str(sealed["hash"])
        seq = sealed.get("seq")
        if isinstance(seq, int) and not isinstance(seq, bool):
            self._last_seq = seq

    def _truncate_back(self) -> None:
        with contextlib.suppress(OSError):  # if it fails, _heal tries again before any write
            os.ftruncate(self._fd, self._size)

    def _heal(self) -> None:
        """Make sure the file ends at the last whole record; record what was lost."""
        try:
            size = os.fstat(self._fd).st_size
            if size > self._size:
                os.ftruncate(self._fd, self._size)
            elif size < self._size:
                raise AuditError(
                    f"audit log {self.path} was truncated under its writer "
                    f"({size} bytes, {self._size} expected); run 'medvla-safety audit verify'"
                )
        except OSError as exc:
            raise AuditError(
                f"audit log {self.path} is unhealthy after a failed write ({self._broken}) "
                f"and cannot be repaired: {exc}"
            ) from None
        if self._lost:
            self._write(
                {
                    "v": RECORD_VERSION,
                    "kind": "unrecorded",
                    "from": self._lost[0],
                    "seq": self._lost[-1],
                    "time": time.time(),
                    "error": self._broken,
                }
            )
            self._lost = []
        self._broken = None

    def close(self) -> None:
        """Write the signed closing checkpoint (with a key), release the lock and close.

        Idempotent.
        """
        with self._lock:
            if self._fd < 0:
                return
            try:
                if self._key is not None and self._broken is None:
                    self._checkpoint("close")
            finally:
                fd, self._fd = self._fd, -1
                os.close(fd)  # releases the lock too

    def __del__(self) -> None:
        # release the descriptor and its lock if the log was never closed (no checkpoint)
        if self._fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> JsonlAuditLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _open_locked(path: Path, flags: int) -> int:
    """A descriptor of ``path`` holding its exclusive writer lock (``fcntl.flock``)."""
    try:
        fd = os.open(path, flags | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise AuditError(f"cannot open audit log {path}: {exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise AuditError(
            f"audit log {path} is already open for writing (another gate or process holds "
            "its lock); a log has exactly one writer: close the other or use another path"
        ) from None
    except OSError as exc:
        os.close(fd)
        raise AuditError(f"cannot open audit log {path}: {exc}") from None
    return fd


def _last_line(path: Path, size: int, block: int = 1 << 16) -> bytes:
    """The last line of a file of ``size`` bytes, without its newline, read backwards."""
    with open(path, "rb") as fh:
        fh.seek(size - 1)
        if fh.read(1) != b"\n":
            raise AuditError(
                f"audit log {path} ends with a torn record (an incomplete last line, as a "
                f"crash during a write leaves): run 'medvla-safety audit repair {path}' to cut "
                "it off (the cut is recorded in the log), then open it again"
            )
        end = pos = size - 1
        pieces: list[bytes] = []
        while pos > 0:
            start = max(0, pos - block)
            fh.seek(start)
            chunk = fh.read(pos - start)
            nl = chunk.rfind(b"\n")
            if nl >= 0:
                pieces.append(chunk[nl + 1 :])
                break
            pieces.append(chunk)
            pos = start
        line = b"".join(reversed(pieces))
        assert len(line) <= end
        return line


@dataclass(frozen=True)
class Repair:
    """What :func:`repair_log` cut off a log's end, and the record that says so.

    Attributes:
        at: The byte offset the repair record starts at: where the torn bytes started (the
            log's size after the cut), or, when the last record was whole but for its
            newline, the offset just after that newline.
        cut_bytes: How many bytes were cut (0 when the last record was kept).
        cut_sha256: The sha256 (hex) of the bytes cut.
        record: The ``repair`` record written in their place (chained and, with a key, signed).
        kept_bytes: The length of a last record that verified but lacked its newline: it was
            kept, its newline added, and nothing was cut (0 otherwise).
    """

    at: int
    cut_bytes: int
    cut_sha256: str
    record: dict[str, Any]
    kept_bytes: int = 0


def repair_log(path: str | os.PathLike[str], *, key: bytes | None = None) -> Repair | None:
    """Cut a torn last record off a log and record the cut in its chain.

    A crash during a write can leave an incomplete last line. Everything before it must
    verify (with ``key`` for a signed log); then the torn bytes are replaced by a ``repair``
    record naming their offset, length and sha256, chained after the last whole record and
    signed with ``key``, so the log opens again and nothing is cut without a trace. The
    record is written over the torn bytes before the file is shortened: a crash during the
    repair leaves the record and a shorter torn tail, which a second repair cuts.

    Only bytes that cannot be a valid record are cut. A last line that lacks only its
    newline but whose chain (and MAC) verifies is a whole record: it is kept, its newline
    written, and a ``repair`` record with ``cut_bytes`` 0 and ``kept_bytes`` its length says
    so.

    Args:
        path: The log.
        key: The log's key (required for a signed log).

    Returns:
        What was cut, or None when the log is intact, or only lacks the closing checkpoint
        of a crashed signed writer (it is left as it is).

    Raises:
        AuditError: The log cannot be read or locked (a writer has it open), or it has a
            problem other than a torn tail (nothing is changed then: inspect it with
            ``medvla-safety audit verify``).
    """
    from medvla_safety.audit.verify import verify_lines

    path = Path(path)
    checked = _check_key(key)
    fd = _open_locked(path, os.O_RDWR)  # not O_APPEND: the repair writes over the torn bytes
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        at = data.rfind(b"\n") + 1
        whole = [line + b"\n" for line in data[:at].split(b"\n")[:-1]]
        torn = data[at:]
        problem = verify_lines([*whole, torn] if torn else whole, key=checked).problem
        if not torn and (problem is None or problem.kind == "truncated"):
            return None  # nothing torn (a crashed signed log has no closing checkpoint)
        if problem is None or problem.kind != "torn" or problem.line != len(whole) + 1:
            what = "no problem" if problem is None else f"{problem.kind} at line {problem.line}"
            raise AuditError(
                f"audit log {path} has a problem other than a torn last record ({what}): "
                "nothing was cut; inspect it with 'medvla-safety audit verify'"
            )
        kept = b""
        whole_tail = verify_lines([*whole, torn + b"\n"], key=checked).problem
        if whole_tail is None or whole_tail.kind == "truncated":
            kept, whole, torn = torn, [*whole, torn + b"\n"], b""  # a whole record: keep it
        prev, last_seq = GENESIS, 0
        if whole:
            last = parse_record(whole[-1][:-1])
            assert isinstance(last, dict)
            if checked is None and "mac" in last:
                raise AuditError(f"audit log {path} is signed: repair it with its key")
            prev = str(last["hash"])
            seq = last.get("seq", last.get("last_seq", 0))
            last_seq = seq if type(seq) is int else 0
        body: dict[str, Any] = {
            "v": RECORD_VERSION,
            "kind": "repair",
            "time": time.time(),
            "at": at + len(kept) + (1 if kept else 0),
            "cut_bytes": len(torn),
            "cut_sha256": hashlib.sha256(torn).hexdigest(),
            "last_seq": last_seq,
        }
        if kept:
            body["kept_bytes"] = len(kept)
        record = seal(body, prev, checked)
        line = (b"\n" if kept else b"") + (canonical(record) + "\n").encode("ascii")
        if os.pwrite(fd, line, at + len(kept)) != len(line):
            raise AuditError(f"cannot write the repair record to {path} (disk full?)")
        os.ftruncate(fd, at + len(kept) + len(line))
        os.fsync(fd)
        return Repair(body["at"], len(torn), record["cut_sha256"], record, len(kept))
    except OSError as exc:
        raise AuditError(f"cannot repair audit log {path}: {exc}") from None
    finally:
        os.close(fd)
