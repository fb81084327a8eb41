"""Repair: a torn last record (a crash during a write) cut off, and the cut recorded.

A log with a torn tail refuses to open (:class:`~medvla_safety.runtime.audit.sinks.JsonlAuditLog`);
:func:`repair_log` (``medvla-safety audit repair``) replaces the torn bytes with a ``repair``
record in the chain, after checking (:func:`~medvla_safety.runtime.audit.verify.verify_lines`) that
everything before them verifies.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from medvla_safety.errors import AuditError
from medvla_safety.runtime.audit.chain import GENESIS, canonical, check_key, parse_record, seal
from medvla_safety.runtime.audit.records import RECORD_VERSION
from medvla_safety.runtime.audit.sinks import open_locked
from medvla_safety.runtime.audit.verify import verify_lines

__all__ = ["Repair", "repair_log"]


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
    path = Path(path)
    checked = check_key(key)
    fd = open_locked(path, os.O_RDWR)  # not O_APPEND: the repair writes over the torn bytes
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
