"""Where the gate writes its records: the sink protocol, an in-memory sink, the JSONL log.

A record is written whole, with one ``os.write`` on an ``O_APPEND`` descriptor (optionally
fsynced), before the decision it describes is returned, so nothing executes unrecorded; a
failed write is truncated away and never surfaces later. With a key the log writes signed
checkpoints (on closing, and every N records or T seconds when asked), so that a re-hashed
forgery or a truncated log is detected by whoever holds the key. A torn last record (a crash
during a write) is never cut off silently: the log refuses to open, and
:func:`~medvla_safety.runtime.audit.repair.repair_log` (``medvla-safety audit repair``) cuts it and
records the cut in the chain.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from medvla_safety.errors import AuditError
from medvla_safety.runtime.audit.chain import (
    GENESIS,
    canonical,
    check_key,
    parse_record,
    record_hash,
    record_mac,
    seal,
    seal_line,
)
from medvla_safety.runtime.audit.records import RECORD_VERSION

__all__ = ["AuditSink", "JsonlAuditLog", "MemoryAuditSink", "open_locked"]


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
            (run :func:`~medvla_safety.runtime.audit.repair.repair_log`), altered or signed with
            another key, or the checkpoint settings are bad (not positive, or without a key).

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
        self._key = check_key(key)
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
        fd = open_locked(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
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
        sealed, data = seal_line(record, self._prev, self._key)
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


def open_locked(path: Path, flags: int) -> int:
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
