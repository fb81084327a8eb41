"""The hash-chained audit log and its verification."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.errors import AuditError
from medvla_safety.runtime.audit import GENESIS, JsonlAuditLog, canonical, record_hash, verify_log
from tests.conftest import done, ready_state, triplet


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
    rewrite(p, [canonical(r) for r in records])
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
    done(gate, gate.check(ready_state(), triplet("ALIGN_NEEDLE")))
    done(gate, gate.check(ready_state(**gate.controlled, camera_ok=False), triplet("INSERT")))
    gate.reset(operator="op", reason="checked")
    gate.close()
    again = Gate.from_spec(spec, allow_unverified=True, audit=p, fsync=True)
    d = again.check(ready_state(), triplet("E_STOP"))
    again.close()
    assert d.sequence == 4
    r = verify_log(p)
    # 4 numbered records (3 decisions, 1 reset) and the 2 completions the plant reported
    assert r.ok and r.records == 6 and r.resets == 1 and r.rejected == 1 and r.allowed == 2
    assert r.kinds == {"decision": 3, "completion": 2, "reset": 1}
    records = [json.loads(x) for x in p.read_text().splitlines()]
    assert [r.get("seq") for r in records] == [1, None, 2, None, 3, 4]
    assert (records[1]["kind"], records[1]["function"]) == ("completion", "ALIGN_NEEDLE")
    assert records[2]["decision"]["reasons"][0]["clause"].startswith("INSERT.vision_ready")
    assert records[2]["state"]["camera_ok"] is False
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


def test_a_log_whose_last_record_is_huge_reopens(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    with JsonlAuditLog(p) as log:
        log.append({"seq": 1, "kind": "note"})
        log.append({"seq": 2, "kind": "note", "blob": "x" * (3 << 20)})  # 3 MiB record
    with JsonlAuditLog(p) as log:
        assert log.last_sequence == 2
        log.append({"seq": 3, "kind": "note"})
    assert verify_log(p).ok and verify_log(p).records == 3


def test_one_writer_per_log(tmp_path: Path, spec: Any) -> None:
    p = tmp_path / "a.jsonl"
    first = Gate.from_spec(spec, allow_unverified=True, audit=p)
    with pytest.raises(AuditError, match="already open for writing"):
        Gate.from_spec(spec, allow_unverified=True, audit=p)
    with pytest.raises(AuditError, match="one writer"):
        JsonlAuditLog(p)
    first.check(ready_state(), triplet("E_STOP"))
    first.close()
    with JsonlAuditLog(p) as again:  # closing releases the lock
        assert again.last_sequence == 1


def test_another_process_is_refused(tmp_path: Path) -> None:
    import subprocess
    import sys

    p = tmp_path / "a.jsonl"
    imports = "import sys; from medvla_safety.runtime.audit import JsonlAuditLog"
    code = f"{imports}; JsonlAuditLog(sys.argv[1])"
    with JsonlAuditLog(p):
        r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True)
        assert r.returncode != 0 and "already open for writing" in r.stderr
    r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(
    ("change", "why"),
    [
        (lambda line: line.replace('"kind":', '"kind":"x","kind":', 1), "duplicate key"),
        (lambda line: line.replace('"note"', '"\\u006eote"'), "canonical"),
        (lambda line: line.replace(",", ", ", 1), "canonical"),
        (lambda line: line + " ", "canonical"),
        (
            lambda line: "{" + ",".join(sorted(line[1:-1].split(","), reverse=True)) + "}",
            "canonical",
        ),
    ],
    ids=["duplicate-key", "escape", "space", "trailing-space", "key-order"],
)
def test_only_canonical_lines_verify(tmp_path: Path, change: Any, why: str) -> None:
    p = tmp_path / "a.jsonl"
    with JsonlAuditLog(p) as log:
        for i in (1, 2, 3):
            log.append({"seq": i, "kind": "note"})
    lines = p.read_text().splitlines()
    lines[1] = change(lines[1])
    rewrite(p, lines)
    r = verify_log(p)
    assert r.problem is not None and (r.problem.kind, r.problem.line) == ("noncanonical", 2)
    assert why in r.problem.message and r.records == 1


KEY = b"k" * 32


def signed_log(path: Path, n: int = 4) -> str:
    with JsonlAuditLog(path, key=KEY) as log:
        for i in range(1, n + 1):
            log.append({"seq": i, "kind": "decision", "decision": {"allowed": True}})
        head = log.head
    return head


def test_a_signed_log_verifies_with_its_key(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    signed_log(p)
    assert verify_log(p, key=KEY).ok and verify_log(p).ok
    r = verify_log(p, key=b"x" * 32)
    assert r.problem is not None and (r.problem.kind, r.problem.line) == ("forged", 1)
    with pytest.raises(AuditError, match="not signed with this key"):
        JsonlAuditLog(p, key=b"x" * 32)
    with pytest.raises(AuditError, match="open it with its key"):
        JsonlAuditLog(p)
    with JsonlAuditLog(p, key=KEY) as log:  # resumes after the checkpoint
        assert log.last_sequence == 4
        log.append({"seq": 5, "kind": "note"})
    assert verify_log(p, key=KEY).ok


def test_a_rehashed_forgery_is_found_with_the_key(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    signed_log(p)
    records = [json.loads(x) for x in p.read_text().splitlines()]
    records[1]["decision"]["allowed"] = False  # forge, and re-hash the whole chain after it
    prev = records[0]["hash"]
    for rec in records[1:]:
        rec["prev"] = prev
        rec["hash"] = prev = record_hash(rec)
    rewrite(p, [canonical(r) for r in records])
    assert verify_log(p).ok  # without the key a full re-hash is undetectable
    r = verify_log(p, key=KEY)
    assert r.problem is not None and (r.problem.kind, r.problem.line) == ("forged", 2)


def test_truncation_is_found_with_the_key_or_the_head(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    head = signed_log(p)
    assert verify_log(p, key=KEY, head=head).ok
    lines = p.read_text().splitlines()
    rewrite(p, lines[:-2])  # the last decision and the closing checkpoint are gone
    assert verify_log(p).ok
    r = verify_log(p, key=KEY)
    assert r.problem is not None and r.problem.kind == "truncated"
    r = verify_log(p, head=head)
    assert r.problem is not None and r.problem.kind == "head"


def test_the_cli_checks_the_key_and_the_head(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from medvla_safety.outputs.cli import app

    p, key = tmp_path / "a.jsonl", tmp_path / "key"
    key.write_bytes(KEY + b"\n")
    head = signed_log(p)
    runner = CliRunner()
    args = ["audit", "verify", str(p), "--key-file", str(key), "--head", head]
    assert runner.invoke(app, args).exit_code == 0
    assert runner.invoke(app, [*args[:-1], "0" * 64]).exit_code == 1
    rewrite(p, p.read_text().splitlines()[:-1])
    r = runner.invoke(app, args[:5])
    assert r.exit_code == 1 and "truncated" in r.output


def test_the_gate_writes_records_of_the_schema_in_records_py(spec: Any) -> None:
    from medvla_safety.canonical import canonical_sha256
    from medvla_safety.runtime.audit import RECORD_VERSION, MemoryAuditSink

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
