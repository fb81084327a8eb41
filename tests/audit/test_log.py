"""The hash-chained audit log and its verification."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.audit import GENESIS, JsonlAuditLog, record_hash, verify_log
from medvla_safety.errors import AuditError
from tests.conftest import ready_state, triplet


def write_log(path: Path, n: int = 5) -> list[dict[str, Any]]:
    with JsonlAuditLog(path) as log:
        for i in range(1, n + 1):
            log.append(
                {
                    "seq": i,
                    "kind": "decision",
                    "time": float(i),
                    "decision": {"allowed": i % 2 == 0},
                }
            )
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_records_are_chained(tmp_path: Path) -> None:
    records = write_log(tmp_path / "a.jsonl")
    assert records[0]["prev"] == GENESIS
    for before, after in itertools.pairwise(records):
        assert after["prev"] == before["hash"] == record_hash(before)
    result = verify_log(tmp_path / "a.jsonl")
    assert result.ok and result.records == 5 and (result.allowed, result.rejected) == (2, 3)


def rewrite(path: Path, lines: list[str]) -> None:
    path.write_text("".join(line + "\n" for line in lines))


def test_an_altered_record_is_found(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    lines = p.read_text().splitlines()
    lines[2] = lines[2].replace('"allowed":false', '"allowed":true')
    rewrite(p, lines)
    r = verify_log(p)
    assert not r.ok and r.problem is not None
    assert (r.problem.kind, r.problem.line, r.records) == ("altered", 3, 2)


def test_an_altered_and_rehashed_record_is_found(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    records = [json.loads(x) for x in p.read_text().splitlines()]
    records[1]["decision"]["allowed"] = False
    records[1]["hash"] = record_hash(records[1])
    rewrite(p, [json.dumps(r) for r in records])
    r = verify_log(p)
    assert r.problem is not None and (r.problem.kind, r.problem.line) == ("altered", 2)


def test_a_missing_record_is_found(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    lines = p.read_text().splitlines()
    del lines[2]
    rewrite(p, lines)
    r = verify_log(p)
    assert r.problem is not None and (r.problem.kind, r.problem.line) == ("missing", 3)


def test_reordered_records_are_found(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    lines = p.read_text().splitlines()
    lines[1], lines[2] = lines[2], lines[1]
    rewrite(p, lines)
    r = verify_log(p)
    assert r.problem is not None and r.problem.kind in ("reordered", "missing")
    assert r.problem.line == 2


def test_a_torn_tail_is_found_and_refused(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    data = p.read_bytes()
    p.write_bytes(data[:-20])
    r = verify_log(p)
    assert r.problem is not None and (r.problem.kind, r.problem.line) == ("torn", 5)
    with pytest.raises(AuditError, match="torn"):
        JsonlAuditLog(p)


def test_a_log_is_continued_across_restarts(tmp_path: Path, spec: Any) -> None:
    p = tmp_path / "audit.jsonl"
    gate = Gate.from_spec(spec, allow_unverified=True, audit=p)
    gate.check(ready_state(), triplet("INSERT"))
    gate.check(ready_state(exposure=0.99), triplet("INSERT"))
    gate.reset(operator="op", reason="checked")
    gate.close()
    again = Gate.from_spec(spec, allow_unverified=True, audit=p, fsync=True)
    d = again.check(ready_state(), triplet("E_STOP"))
    again.close()
    assert d.sequence == 4
    r = verify_log(p)
    assert r.ok and r.records == 4 and r.resets == 1 and r.rejected == 1 and r.allowed == 2
    records = [json.loads(x) for x in p.read_text().splitlines()]
    assert records[1]["decision"]["reasons"][0]["clause"].startswith("INSERT.vision_ready")
    assert records[1]["state"]["exposure"] == 0.99
    assert records[0]["spec"]["sha256"] == spec.sha256


def test_non_json_values_are_recorded_not_fatal(tmp_path: Path, spec: Any) -> None:
    p = tmp_path / "audit.jsonl"
    gate = Gate.from_spec(spec, allow_unverified=True, audit=p)
    d = gate.check(ready_state(exposure=float("nan"), extra=object()), object())  # type: ignore[arg-type]
    gate.close()
    assert not d.allowed
    assert verify_log(p).ok
    rec = json.loads(p.read_text())
    assert rec["state"]["exposure"] == {"$float": "nan"}
    assert rec["proposal"]["$type"] == "object"


def test_an_altered_last_record_is_refused_on_open(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p, 2)
    lines = p.read_text().splitlines()
    lines[-1] = lines[-1].replace('"time":2.0', '"time":3.0')
    rewrite(p, lines)
    with pytest.raises(AuditError, match="altered"):
        JsonlAuditLog(p)


def test_the_gate_writes_records_of_the_schema_in_records_py(spec: Any) -> None:
    from medvla_safety.audit import RECORD_VERSION, MemoryAuditSink
    from medvla_safety.canonical import canonical_sha256

    sink = MemoryAuditSink()
    gate = Gate.from_spec(spec, allow_unverified=True, audit=sink)
    state = {**spec.example_state(), "timestamp": gate.clock()}
    gate.check(state, triplet("INSERT"))
    gate.reset(operator="ana", reason="checked")
    decision, reset = sink.records
    for rec in (decision, reset):
        assert rec["v"] == RECORD_VERSION
        assert rec["spec"] == spec.ref.to_json()
        assert rec["hash"] == canonical_sha256({k: v for k, v in rec.items() if k != "hash"})
    assert (decision["kind"], reset["kind"]) == ("decision", "reset")
    assert reset["cleared"][0]["check"] == "guard"
