"""A torn last record is repaired explicitly (and the repair recorded), never cut by hand; a
signed log writes periodic checkpoints, so a crash leaves at most a window unattested."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.errors import AuditError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.audit import JsonlAuditLog, repair_log, verify_log
from tests.audit.test_log import KEY, signed_log, write_log


def tear(path: Path, keep: int = 30) -> bytes:
    """Append the first ``keep`` bytes of a copy of the last record: a write cut by a crash."""
    line = path.read_bytes().splitlines(keepends=True)[-1]
    with path.open("ab") as fh:
        fh.write(line[:keep])
    return line[:keep]


def records(path: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in path.read_bytes().splitlines()]


def test_a_torn_log_is_refused_until_repaired_and_the_repair_is_in_the_chain(
    tmp_path: Path,
) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    before = records(p)
    cut = tear(p)
    r = verify_log(p)  # verify still reports the torn tail
    assert r.problem is not None and (r.problem.kind, r.problem.line) == ("torn", 6)
    with pytest.raises(AuditError, match=f"torn.*medvla-safety audit repair {p}"):
        JsonlAuditLog(p)
    done = repair_log(p)
    assert done is not None
    assert (done.at, done.cut_bytes) == (
        sum(len(x) + 1 for x in p.read_bytes().split(b"\n")[:5]),
        30,
    )
    assert done.cut_sha256 == hashlib.sha256(cut).hexdigest()
    after = records(p)
    assert after[:5] == before and len(after) == 6
    rep = after[5]
    assert (rep["kind"], rep["at"], rep["cut_bytes"], rep["cut_sha256"]) == (
        "repair",
        done.at,
        30,
        done.cut_sha256,
    )
    assert rep["prev"] == before[-1]["hash"] and rep["last_seq"] == 5
    result = verify_log(p)
    assert result.ok and result.repairs == 1 and result.records == 6
    with JsonlAuditLog(p) as log:  # it reopens, and goes on after the last decision
        assert log.last_sequence == 5
        log.append({"seq": 6, "kind": "note"})
    assert verify_log(p).ok
    assert repair_log(p) is None  # nothing torn: nothing changes


def test_a_torn_first_record_is_repaired_from_genesis(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    p.write_bytes(b'{"decision":{"allo')
    done = repair_log(p)
    assert done is not None and (done.at, done.cut_bytes) == (0, 18)
    assert records(p)[0]["prev"] == "0" * 64
    assert verify_log(p).ok


def test_repair_refuses_a_log_with_another_problem(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    lines = p.read_bytes().splitlines(keepends=True)
    lines[1] = lines[1].replace(b'"allowed":true', b'"allowed":false')
    p.write_bytes(b"".join(lines))
    tear(p)
    data = p.read_bytes()
    with pytest.raises(AuditError, match=r"other than a torn last record.*altered at line 2"):
        repair_log(p)
    assert p.read_bytes() == data  # nothing was cut
    q = tmp_path / "b.jsonl"
    write_log(q)
    with q.open("ab") as fh:
        fh.write(b"not a record\n")  # a whole last line, but not a record: not a crash's
    with pytest.raises(AuditError, match="malformed at line 6"):
        repair_log(q)


def test_repair_refuses_while_a_writer_has_the_log(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    with JsonlAuditLog(p) as log:
        log.append({"seq": 1, "kind": "note"})
        with pytest.raises(AuditError, match="open for writing"):
            repair_log(p)
    with pytest.raises(AuditError, match="cannot open"):
        repair_log(tmp_path / "missing.jsonl")


def test_a_signed_log_is_repaired_only_with_its_key(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    signed_log(p)
    tear(p)
    with pytest.raises(AuditError, match="signed: repair it with its key"):
        repair_log(p)
    with pytest.raises(AuditError, match="forged at line 1"):
        repair_log(p, key=b"x" * 32)
    whole = p.read_bytes()
    crashed = tmp_path / "crashed.jsonl"  # a signed writer that crashed between records
    crashed.write_bytes(whole[: whole.rindex(b"\n", 0, len(whole) - 31) + 1])
    assert verify_log(crashed, key=KEY).problem.kind == "truncated"  # type: ignore[union-attr]
    assert repair_log(crashed, key=KEY) is None
    done = repair_log(p, key=KEY)
    assert done is not None and "mac" in done.record
    # the repaired log is signed up to the repair; its next writer closes it
    r = verify_log(p, key=KEY)
    assert r.problem is not None and r.problem.kind == "truncated"
    with JsonlAuditLog(p, key=KEY) as log:
        assert log.last_sequence == 4
    r = verify_log(p, key=KEY)
    assert r.ok and r.repairs == 1


def test_a_crash_during_the_repair_leaves_the_record_and_a_shorter_tear(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = tmp_path / "a.jsonl"
    with JsonlAuditLog(p) as log:
        log.append({"seq": 1, "kind": "note", "text": "x" * 2000})
    cut = tear(p, keep=1500)
    with monkeypatch.context() as m:
        m.setattr(os, "ftruncate", lambda fd, n: (_ for _ in ()).throw(OSError(errno.EIO, "io")))
        with pytest.raises(AuditError, match="cannot repair"):
            repair_log(p)
    lines = p.read_bytes().split(b"\n")
    assert json.loads(lines[1])["cut_sha256"] == hashlib.sha256(cut).hexdigest()
    second = repair_log(p)  # the rest of the tear, after the first repair record
    assert second is not None and second.cut_bytes == len(lines[2])
    kinds = [r["kind"] for r in records(p)]
    assert kinds == ["note", "repair", "repair"] and verify_log(p).repairs == 2


# ---- the command line ---------------------------------------------------------------------
def flat(text: str) -> str:
    """The console's output without its line wrapping."""
    return " ".join(text.split())


def test_the_cli_reports_a_tear_and_repairs_it(tmp_path: Path) -> None:
    runner = CliRunner()
    p = tmp_path / "a.jsonl"
    write_log(p)
    tear(p)
    r = runner.invoke(app, ["audit", "verify", str(p)])
    assert r.exit_code == 1 and "torn record at line 6" in flat(r.output)
    r = runner.invoke(app, ["audit", "repair", str(p)])
    assert r.exit_code == 0 and "REPAIRED" in r.output and "cut 30 bytes" in flat(r.output)
    r = runner.invoke(app, ["audit", "verify", str(p)])
    assert r.exit_code == 0 and "1 repairs" in flat(r.output)
    r = runner.invoke(app, ["audit", "repair", str(p), "--format", "json"])
    assert r.exit_code == 0 and json.loads(r.output) == {"repaired": False}


def test_the_cli_refuses_to_repair_what_is_not_a_tear(tmp_path: Path) -> None:
    runner = CliRunner()
    p, key = tmp_path / "a.jsonl", tmp_path / "key"
    key.write_bytes(KEY)
    signed_log(p)
    tear(p)
    r = runner.invoke(app, ["audit", "repair", str(p)])
    assert r.exit_code == 1 and "NOT REPAIRED" in r.output
    r = runner.invoke(app, ["audit", "repair", str(p), "--key-file", str(key), "--format", "json"])
    body = json.loads(r.output)
    assert r.exit_code == 0 and body["repaired"] is True and body["cut_bytes"] == 30


# ---- periodic checkpoints -----------------------------------------------------------------
def crashed_copy(log: JsonlAuditLog, into: Path) -> Path:
    """The log's bytes as a crash now would leave them (no closing checkpoint)."""
    into.write_bytes(log.path.read_bytes())
    return into


def test_checkpoints_every_n_records(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    log = JsonlAuditLog(p, key=KEY, checkpoint_every=3)
    for i in range(1, 8):
        log.append({"seq": i, "kind": "note"})
    crash = crashed_copy(log, tmp_path / "crash.jsonl")
    log.close()
    kinds = [(r["kind"], r.get("event"), r.get("last_seq")) for r in records(p)]
    assert [k for k in kinds if k[0] == "checkpoint"] == [
        ("checkpoint", "open", 0),
        ("checkpoint", "periodic", 3),
        ("checkpoint", "periodic", 6),
        ("checkpoint", "close", 7),
    ]
    assert records(p)[4]["every"] == 3
    assert verify_log(p, key=KEY).ok
    r = verify_log(crash, key=KEY)  # a crash after record 7: one record after checkpoint 6
    assert r.problem is not None and r.problem.kind == "truncated"
    assert (r.last_checkpoint, r.records) == (9, 10)
    assert "the last signed checkpoint is line 9, 1 records after it" in r.problem.message


def test_checkpoints_every_t_seconds(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    with JsonlAuditLog(p, key=KEY, checkpoint_interval_s=0.05) as log:
        log.append({"seq": 1, "kind": "note"})
        log.append({"seq": 2, "kind": "note"})
        time.sleep(0.06)
        log.append({"seq": 3, "kind": "note"})  # the first record after T: a checkpoint
        log.append({"seq": 4, "kind": "note"})
        log.checkpoint()  # an idle log is signed on request
    events = [(r.get("event"), r.get("last_seq")) for r in records(p) if r["kind"] == "checkpoint"]
    assert events == [("open", 0), ("periodic", 3), ("periodic", 4), ("close", 4)]
    assert records(p)[4]["interval_s"] == 0.05
    assert verify_log(p, key=KEY).ok


@pytest.mark.parametrize(
    ("kwargs", "why"),
    [
        ({"checkpoint_every": 5}, "need the log's key"),
        ({"checkpoint_interval_s": 1.0}, "need the log's key"),
        ({"key": KEY, "checkpoint_every": 0}, "positive int"),
        ({"key": KEY, "checkpoint_every": True}, "positive int"),
        ({"key": KEY, "checkpoint_interval_s": 0}, "> 0"),
        ({"key": KEY, "checkpoint_interval_s": float("inf")}, "> 0"),
        ({"key": KEY, "checkpoint_interval_s": "1"}, "number of seconds"),
    ],
)
def test_bad_checkpoint_settings_are_refused(
    tmp_path: Path, kwargs: dict[str, Any], why: str
) -> None:
    with pytest.raises(AuditError, match=why):
        JsonlAuditLog(tmp_path / "a.jsonl", **kwargs)
    with JsonlAuditLog(tmp_path / "b.jsonl") as log, pytest.raises(AuditError, match="signed"):
        log.checkpoint()


def test_a_failed_checkpoint_keeps_the_record_and_heals_before_the_next(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = tmp_path / "a.jsonl"
    log = JsonlAuditLog(p, key=KEY, checkpoint_every=2)
    log.append({"seq": 1, "kind": "note"})
    real = os.write

    def fail_checkpoints(fd: int, data: bytes) -> int:
        if fd == log._fd and b'"kind":"checkpoint"' in data:
            real(fd, data[:10])
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)

    with monkeypatch.context() as m:
        m.setattr(os, "write", fail_checkpoints)
        log.append({"seq": 2, "kind": "note"})  # written; its checkpoint is not
        assert not log.healthy
    log.append({"seq": 3, "kind": "note"})  # heals, writes, and checkpoints (still due)
    assert log.healthy
    log.close()
    kinds = [(r["kind"], r.get("seq", r.get("last_seq"))) for r in records(p)]
    assert kinds == [
        ("checkpoint", 0),
        ("note", 1),
        ("note", 2),
        ("note", 3),
        ("checkpoint", 3),
        ("checkpoint", 3),
    ]
    assert verify_log(p, key=KEY).ok


def test_repair_keeps_a_last_record_that_verifies_but_lacks_its_newline(tmp_path: Path) -> None:
    # the last record is whole and correctly chained: only its newline is missing. Repair
    # must not cut it (an allowed decision would vanish and verify would then pass)
    p = tmp_path / "a.jsonl"
    write_log(p)
    before = records(p)
    data = p.read_bytes()
    p.write_bytes(data[:-1])
    assert verify_log(p).problem is not None  # torn as it stands
    done = repair_log(p)
    assert done is not None
    assert (done.cut_bytes, done.kept_bytes) == (0, len(data) - 1 - data[:-1].rfind(b"\n") - 1)
    after = records(p)
    assert after[:5] == before  # every record kept, the last one included
    rep = after[5]
    assert (rep["kind"], rep["cut_bytes"], rep["kept_bytes"]) == ("repair", 0, done.kept_bytes)
    assert rep["prev"] == before[-1]["hash"] and rep["at"] == len(data) == done.at
    result = verify_log(p)
    assert result.ok and result.records == 6 and result.repairs == 1
    r = CliRunner().invoke(app, ["audit", "repair", str(p)])
    assert r.exit_code == 0 and "nothing to repair" in flat(r.output)


def test_repair_keeps_a_signed_last_record_only_with_its_key(tmp_path: Path) -> None:
    p = tmp_path / "s.jsonl"
    signed_log(p)
    data = p.read_bytes()
    p.write_bytes(data[:-1])
    with pytest.raises(AuditError):
        repair_log(p)  # signed: needs its key
    done = repair_log(p, key=KEY)
    assert done is not None and done.cut_bytes == 0 and done.kept_bytes > 0
    assert "mac" in done.record and p.read_bytes().startswith(data)
    # signed up to the repair, every old record kept; the next writer closes it
    r = verify_log(p, key=KEY)
    assert r.problem is not None and r.problem.kind == "truncated"
    with JsonlAuditLog(p, key=KEY) as log:
        assert log.last_sequence == 4
    r = verify_log(p, key=KEY)
    assert r.ok and r.repairs == 1


def test_the_cli_says_what_it_kept(tmp_path: Path) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    p.write_bytes(p.read_bytes()[:-1])
    r = CliRunner().invoke(app, ["audit", "repair", str(p)])
    assert r.exit_code == 0 and "cut nothing" in flat(r.output) and "kept" in flat(r.output)
    r = CliRunner().invoke(app, ["audit", "verify", str(p)])
    assert r.exit_code == 0 and "6 records intact" in flat(r.output)
