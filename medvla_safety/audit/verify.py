"""Verifying an audit log: the first altered, reordered, missing or torn record."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from medvla_safety.audit.log import GENESIS, record_hash

__all__ = ["Problem", "VerifyResult", "verify_lines", "verify_log"]

ProblemKind = Literal["torn", "malformed", "altered", "reordered", "missing", "unreadable"]


@dataclass(frozen=True)
class Problem:
    """The first problem found in a log.

    Attributes:
        kind: ``torn`` (a partial last line), ``malformed`` (not a record), ``altered`` (its
            hash does not match its content), ``reordered``, ``missing`` (a gap in the chain),
            or ``unreadable`` (the file cannot be read).
        line: 1-based line number.
        sequence: The record's sequence number, when it has one.
        message: What was found, for people.
    """

    kind: ProblemKind
    line: int
    sequence: int | None
    message: str


@dataclass(frozen=True)
class VerifyResult:
    """What verifying a log found."""

    ok: bool
    records: int
    problem: Problem | None = None
    kinds: dict[str, int] = field(default_factory=dict)
    first_time: float | None = None
    last_time: float | None = None
    allowed: int = 0
    rejected: int = 0
    resets: int = 0
    specs: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "ok": self.ok,
            "records": self.records,
            "problem": None if self.problem is None else self.problem.__dict__,
            "kinds": self.kinds,
            "allowed": self.allowed,
            "rejected": self.rejected,
            "resets": self.resets,
            "specs": list(self.specs),
            "first_time": self.first_time,
            "last_time": self.last_time,
        }


def verify_lines(lines: list[bytes]) -> VerifyResult:
    """Verify a log given as raw lines (each without its newline; the last may be torn)."""
    prev, expect_seq = GENESIS, None
    kinds: Counter[str] = Counter()
    allowed = rejected = resets = 0
    specs: list[str] = []
    first_time = last_time = None
    count = 0
    by_hash: dict[str, int] = {}

    def fail(kind: ProblemKind, line: int, seq: int | None, msg: str) -> VerifyResult:
        return VerifyResult(
            False,
            count,
            Problem(kind, line, seq, msg),
            dict(kinds),
            first_time,
            last_time,
            allowed,
            rejected,
            resets,
            tuple(specs),
        )

    for i, raw in enumerate(lines, start=1):
        torn = i == len(lines) and not raw.endswith(b"\n")
        text = raw.rstrip(b"\n")
        if not text.strip():
            return fail("malformed", i, None, "empty line")
        try:
            rec = json.loads(text)
        except ValueError:
            if torn:
                return fail("torn", i, None, "the last record is incomplete (torn write)")
            return fail("malformed", i, None, "not valid JSON")
        if not isinstance(rec, dict) or "hash" not in rec or "prev" not in rec:
            return fail("malformed", i, None, "not an audit record (no hash/prev)")
        seq = rec.get("seq") if isinstance(rec.get("seq"), int) else None
        if record_hash(rec) != rec["hash"]:
            return fail("altered", i, seq, "the record's content does not match its hash")
        if torn:
            return fail("torn", i, seq, "the last record has no final newline (torn write)")
        if rec["prev"] != prev:
            if rec["prev"] in by_hash:
                return fail(
                    "reordered",
                    i,
                    seq,
                    f"chained after line {by_hash[rec['prev']]}, not after line {i - 1}",
                )
            if expect_seq is not None and seq is not None and seq > expect_seq:
                return fail(
                    "missing",
                    i,
                    seq,
                    f"records {expect_seq}..{seq - 1} are missing before this one",
                )
            if i == 1:
                return fail("missing", i, seq, "the log does not start at the first record")
            if expect_seq is not None and seq == expect_seq:
                count -= 1
                return fail(
                    "altered",
                    i - 1,
                    seq - 1,
                    "the record was altered and its hash recomputed: the next record "
                    "is not chained to it",
                )
            return fail("missing", i, seq, "the chain is broken: the previous record is missing")
        if expect_seq is not None and seq is not None and seq != expect_seq:
            kind: ProblemKind = "reordered" if seq < expect_seq else "missing"
            return fail(kind, i, seq, f"sequence {seq} where {expect_seq} was expected")
        by_hash[rec["hash"]] = i
        prev = rec["hash"]
        expect_seq = seq + 1 if seq is not None else None
        count += 1
        kind_name = str(rec.get("kind", "?"))
        kinds[kind_name] += 1
        if kind_name == "decision":
            if rec.get("decision", {}).get("allowed") is True:
                allowed += 1
            else:
                rejected += 1
        elif kind_name == "reset":
            resets += 1
        t = rec.get("time")
        if isinstance(t, int | float):
            first_time = t if first_time is None else first_time
            last_time = t
        spec = rec.get("spec")
        if isinstance(spec, dict):
            label = f"{spec.get('id')} {spec.get('version')} {str(spec.get('sha256'))[:12]}"
            if label not in specs:
                specs.append(label)
    return VerifyResult(
        True,
        count,
        None,
        dict(kinds),
        first_time,
        last_time,
        allowed,
        rejected,
        resets,
        tuple(specs),
    )


def verify_log(path: str | Path) -> VerifyResult:
    """Verify the audit log at ``path``.

    Example:
        >>> import tempfile, pathlib
        >>> from medvla_safety.audit.log import JsonlAuditLog
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.jsonl"
        >>> with JsonlAuditLog(p) as log:
        ...     _ = log.append({"seq": 1, "kind": "note"})
        >>> verify_log(p).ok
        True
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        return VerifyResult(False, 0, Problem("unreadable", 0, None, f"cannot read: {exc}"))
    if not data:
        return VerifyResult(True, 0)
    lines = data.splitlines(keepends=True)
    return verify_lines(lines)
