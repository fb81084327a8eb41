"""Verifying an audit log: the first altered, reordered, missing, torn or forged record.

Every line must be exactly the canonical form of its record. With the log's key, every record
must carry its HMAC and the log must end with the signed checkpoint its writer wrote on
closing, so a re-hashed forgery and a truncation are found; ``head`` (a hash kept elsewhere,
e.g. :attr:`~medvla_safety.runtime.audit.JsonlAuditLog.head`) must be the hash of one of its
records.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from medvla_safety.runtime.audit.chain import GENESIS, parse_record, record_hash, record_mac

__all__ = ["Problem", "VerifyResult", "verify_lines", "verify_log"]

ProblemKind = Literal[
    "torn",
    "malformed",
    "noncanonical",
    "altered",
    "forged",
    "reordered",
    "missing",
    "truncated",
    "head",
    "unreadable",
]


@dataclass(frozen=True)
class Problem:
    """The first problem found in a log.

    Attributes:
        kind: ``torn`` (a partial last line), ``malformed`` (not a record),
            ``noncanonical`` (a record, but not written exactly in its canonical form: duplicate
            keys, other escapes, spacing), ``altered`` (its hash does not match its content),
            ``forged`` (with a key: its MAC is missing or wrong), ``reordered``, ``missing`` (a
            gap in the chain), ``truncated`` (with a key: no closing checkpoint at the end),
            ``head`` (the expected head is not in the log), or ``unreadable``.
        line: 1-based line number.
        sequence: The record's sequence number, when it has one.
        message: What was found, for people.
    """

    kind: ProblemKind
    line: int
    sequence: int | None
    message: str


@dataclass(frozen=True, kw_only=True)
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
    repairs: int = 0
    last_checkpoint: int | None = None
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
            "repairs": self.repairs,
            "last_checkpoint": self.last_checkpoint,
            "specs": list(self.specs),
            "first_time": self.first_time,
            "last_time": self.last_time,
        }


def verify_lines(
    lines: list[bytes], *, key: bytes | None = None, head: str | None = None
) -> VerifyResult:
    """Verify a log given as raw lines (each with its newline; the last may be torn).

    Args:
        lines: The log's lines.
        key: The log's key: check every record's MAC and the closing checkpoint.
        head: A record hash kept outside the log: it must be in the log.
    """
    prev, expect_seq = GENESIS, None
    kinds: Counter[str] = Counter()
    allowed = rejected = resets = 0
    checkpoint: int | None = None  # the line of the last checkpoint
    specs: list[str] = []
    first_time = last_time = None
    count = 0
    by_hash: dict[str, int] = {}
    last: dict[str, Any] | None = None
    seq: int | None = None

    def result(problem: Problem | None) -> VerifyResult:
        return VerifyResult(
            ok=problem is None,
            records=count,
            problem=problem,
            kinds=dict(kinds),
            first_time=first_time,
            last_time=last_time,
            allowed=allowed,
            rejected=rejected,
            resets=resets,
            repairs=kinds["repair"],
            last_checkpoint=checkpoint,
            specs=tuple(specs),
        )

    def fail(kind: ProblemKind, line: int, seq: int | None, msg: str) -> VerifyResult:
        return result(Problem(kind, line, seq, msg))

    for i, raw in enumerate(lines, start=1):
        torn = i == len(lines) and not raw.endswith(b"\n")
        text = raw[:-1] if raw.endswith(b"\n") else raw
        if not text.strip():
            return fail("malformed", i, None, "empty line")
        parsed = parse_record(text)
        if isinstance(parsed, str):
            if torn:
                return fail("torn", i, None, "the last record is incomplete (torn write)")
            kind_of: ProblemKind = "noncanonical" if "canonical" in parsed else "malformed"
            if parsed.startswith("duplicate key"):
                kind_of = "noncanonical"
            return fail(kind_of, i, None, parsed)
        rec = last = parsed
        seq = rec.get("seq") if _is_int(rec.get("seq")) else None
        if record_hash(rec) != rec["hash"]:
            return fail("altered", i, seq, "the record's content does not match its hash")
        if key is not None and rec.get("mac") != record_mac(key, str(rec["hash"])):
            what = "has no MAC" if "mac" not in rec else "has a MAC that does not match"
            return fail("forged", i, seq, f"the record {what} under this key")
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
        kind_name = str(rec.get("kind", "?"))
        # an "unrecorded" record stands for the records from "from" to "seq" that failed
        first = rec.get("from") if kind_name == "unrecorded" and _is_int(rec.get("from")) else seq
        if expect_seq is not None and first is not None and first != expect_seq:
            kind: ProblemKind = "reordered" if first < expect_seq else "missing"
            return fail(kind, i, seq, f"sequence {first} where {expect_seq} was expected")
        by_hash[rec["hash"]] = i
        prev = rec["hash"]
        if seq is not None:  # a record without a sequence (a checkpoint) keeps the count going
            expect_seq = seq + 1
        count += 1
        kinds[kind_name] += 1
        if kind_name == "decision":
            if rec.get("decision", {}).get("allowed") is True:
                allowed += 1
            else:
                rejected += 1
        elif kind_name == "reset":
            resets += 1
        elif kind_name == "checkpoint":
            checkpoint = i
        t = rec.get("time")
        if isinstance(t, int | float):
            first_time = t if first_time is None else first_time
            last_time = t
        spec = rec.get("spec")
        if isinstance(spec, dict):
            label = f"{spec.get('id')} {spec.get('version')} {str(spec.get('sha256'))[:12]}"
            if label not in specs:
                specs.append(label)
    return result(_end_problem(lines, key, head, last, seq, checkpoint, count, by_hash))


def _end_problem(
    lines: list[bytes],
    key: bytes | None,
    head: str | None,
    last: dict[str, Any] | None,
    seq: int | None,
    checkpoint: int | None,
    count: int,
    by_hash: dict[str, int],
) -> Problem | None:
    """The problem at the end of a log whose every record verified, else None.

    With a key: no closing checkpoint; with a head: no record with that hash.
    """
    if key is not None and (last is None or not _closing_checkpoint(last)):
        covered = (
            "no signed checkpoint"
            if checkpoint is None
            else f"the last signed checkpoint is line {checkpoint}, "
            f"{count - checkpoint} records after it"
        )
        return Problem(
            "truncated",
            len(lines),
            seq,
            "the log does not end with its writer's signed closing checkpoint: it was "
            "truncated after this line, or its writer stopped without closing (a crash); "
            f"{covered}",
        )
    if head is not None and head not in by_hash:
        return Problem(
            "head",
            len(lines),
            None,
            f"no record has the expected head hash {head[:16]}…: the log was truncated "
            "before it, or rewritten",
        )
    return None


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _closing_checkpoint(rec: dict[str, Any]) -> bool:
    return rec.get("kind") == "checkpoint" and rec.get("event") == "close"


def verify_log(
    path: str | Path, *, key: bytes | None = None, head: str | None = None
) -> VerifyResult:
    """Verify the audit log at ``path`` (with its key and an expected head, when given).

    Example:
        >>> import tempfile, pathlib
        >>> from medvla_safety.runtime.audit.sinks import JsonlAuditLog
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.jsonl"
        >>> with JsonlAuditLog(p) as log:
        ...     _ = log.append({"seq": 1, "kind": "note"})
        >>> verify_log(p).ok
        True
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        return VerifyResult(
            ok=False, records=0, problem=Problem("unreadable", 0, None, f"cannot read: {exc}")
        )
    lines = data.split(b"\n")
    lines = [line + b"\n" for line in lines[:-1]] + ([lines[-1]] if lines[-1] else [])
    return verify_lines(lines, key=key, head=head)
