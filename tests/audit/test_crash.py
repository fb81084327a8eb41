"""Crash consistency of the audit log, in the spirit of SQLite's crash tests.

A writer process is killed (SIGKILL) at random points, with and without fsync, and signed with
periodic checkpoints; the torn record a kill may leave is repaired (cut, and the cut recorded in
the chain) before the next writer resumes; writes fail by
injection (``os.write`` raising, writing short, ENOSPC after a partial write; ``os.fsync``
failing); the disk fills up (a real file-size limit, so the kernel itself writes short). Each
time the log verifies up to its last whole record, and every decision a caller saw returned is
in it with its verdict; a decision that could not be recorded is a rejection and never
surfaces later.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.errors import AuditError
from medvla_safety.runtime.audit import JsonlAuditLog, repair_log, verify_log
from tests.audit.workload import KEY, READY, assert_log_holds, make_gate, run, whole_records
from tests.conftest import done

ROOT = Path(__file__).resolve().parents[2]


def writer(path: Path, fsync: bool, seed: int, n: int, *extra: str) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "tests.audit.workload", str(path), "1" if fsync else "0"]
    return subprocess.Popen(
        [*cmd, str(seed), str(n), *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )


def drain(proc: subprocess.Popen[bytes], into: list[dict[str, Any]]) -> threading.Thread:
    """Read the writer's events as they come, so it never blocks on a full pipe."""

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.endswith(b"\n"):
                into.append(json.loads(line))
        proc.stdout.close()

    t = threading.Thread(target=read, daemon=True)
    t.start()
    return t


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fsync", "every"), [(False, 0), (True, 0), (False, 5)], ids=["flush", "fsync", "signed"]
)
def test_sigkill_at_random_points(tmp_path: Path, fsync: bool, every: int) -> None:
    rng = random.Random(14 + fsync + every)
    path = tmp_path / "audit.jsonl"
    key = KEY if every else None
    torn = 0
    for generation in range(4):  # each writer resumes the log the one before was killed on
        events: list[dict[str, Any]] = []
        proc = writer(path, fsync, generation, 1_000_000, "0", str(every))
        reader = drain(proc, events)
        deadline = time.monotonic() + 10
        while len(events) < 2 and time.monotonic() < deadline:  # ready, and a first decision
            time.sleep(0.002)
        assert len(events) >= 2 and events[0]["kind"] == "ready", "the writer did not start"
        time.sleep(rng.uniform(0.005, 0.08))
        proc.kill()
        proc.wait()
        reader.join(5)
        seen = [e for e in events if e["kind"] in ("decision", "reset")]
        if generation % 2:  # a crash inside a write (power lost): part of a record reached disk
            line = path.read_bytes().splitlines(keepends=True)[-1]
            with path.open("ab") as fh:
                fh.write(line[: rng.randrange(1, len(line) - 1)])
        records = assert_log_holds(path, seen, key)
        result = verify_log(path, key=key)
        if every:  # a crash leaves at most `every` records after the last signed checkpoint
            assert not result.ok and result.last_checkpoint is not None
            assert result.records - result.last_checkpoint <= every
        last_seq = max(r.get("seq", r.get("last_seq", 0)) for r in records)
        if result.problem is None or result.problem.kind != "torn":
            with JsonlAuditLog(path, key=key) as log:  # an intact log reopens where it stopped
                assert log.last_sequence == last_seq
            continue
        # a torn last record: refused on reopening, the rest intact; repaired to go on
        torn += 1
        with pytest.raises(AuditError, match=r"torn.*audit repair"):
            JsonlAuditLog(path, key=key)
        data = path.read_bytes()
        cut = data[data.rindex(b"\n") + 1 :]
        done = repair_log(path, key=key)
        assert done is not None and done.cut_bytes == len(cut) > 0
        assert done.cut_sha256 == hashlib.sha256(cut).hexdigest()
        last = whole_records(path)[-1]
        assert last["kind"] == "repair" and last["cut_sha256"] == done.cut_sha256
        assert last["prev"] == records[-1]["hash"] and last["last_seq"] == last_seq
        assert verify_log(path, key=key).repairs == torn
        with JsonlAuditLog(path, key=key) as log:
            assert log.last_sequence == last_seq
    final = verify_log(path, key=key)
    assert final.ok and final.repairs == torn >= 2


class Faults:
    """An ``os.write``/``os.fsync`` that fail at random on the log's descriptor."""

    def __init__(self, log: JsonlAuditLog, seed: int, rate: float = 0.15) -> None:
        self.log, self.rng, self.rate = log, random.Random(seed), rate
        self.real_write, self.real_fsync = os.write, os.fsync
        self.injected: dict[str, int] = {"raise": 0, "short": 0, "enospc": 0, "fsync": 0}

    def write(self, fd: int, data: bytes) -> int:
        if fd != self.log._fd or self.rng.random() > self.rate:
            return self.real_write(fd, data)
        how = self.rng.choice(["raise", "short", "enospc"])
        self.injected[how] += 1
        if how == "raise":
            raise OSError(errno.EIO, "injected I/O error")
        cut = self.rng.randrange(1, len(data))
        self.real_write(fd, data[:cut])
        if how == "short":
            return cut
        raise OSError(errno.ENOSPC, "No space left on device (injected, after a partial write)")

    def fsync(self, fd: int) -> None:
        if fd == self.log._fd and self.rng.random() < self.rate / 3:
            self.injected["fsync"] += 1
            raise OSError(errno.EIO, "injected fsync failure")
        self.real_fsync(fd)


@pytest.mark.parametrize(("seed", "fsync"), [(1, True), (2, False), (3, False)])
def test_injected_write_failures(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, seed: int, fsync: bool
) -> None:
    path = tmp_path / "audit.jsonl"
    log = JsonlAuditLog(path, fsync=fsync)
    gate = make_gate(log)
    faults = Faults(log, seed)
    seen: list[dict[str, Any]] = []
    with monkeypatch.context() as m:
        m.setattr(os, "write", faults.write)
        m.setattr(os, "fsync", faults.fsync)
        run(gate, 300, seed, seen.append)
    gate.close()
    assert all(n > 0 for how, n in faults.injected.items() if fsync or how != "fsync")
    failed = [e for e in seen if e.get("audit_failed")]
    assert failed, "no decision met a failed write"
    records = assert_log_holds(path, seen)
    assert verify_log(path).ok
    assert any(r["kind"] == "unrecorded" for r in records)
    with JsonlAuditLog(path) as again:  # and it reopens
        assert again.last_sequence == records[-1]["seq"]


def test_a_failed_write_latches_the_gate_until_the_log_is_healthy(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "audit.jsonl"
    log = JsonlAuditLog(path)
    gate = make_gate(log)
    assert done(
        gate, gate.check(READY, "<think></think><answer></answer><function>ALIGN_NEEDLE</function>")
    ).allowed
    size = path.stat().st_size
    real = os.write

    def full(fd: int, data: bytes) -> int:
        if fd == log._fd:
            real(fd, data[:7])  # a partial record reaches the file, then the disk is full
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)

    insert = "<think></think><answer></answer><function>ALIGN_NEEDLE</function>"  # repeatable
    with monkeypatch.context() as m:
        m.setattr(os, "write", full)
        d = done(gate, gate.check({**READY, **gate.controlled}, insert))
        assert not d.allowed and d.reasons[-1].check == "audit" and gate.latched
        assert path.stat().st_size == size and not log.healthy  # nothing of it stays
        assert not done(gate, gate.check({**READY, **gate.controlled}, insert)).allowed
        with pytest.raises(AuditError):
            gate.reset(operator="op", reason="disk still full")
        assert gate.latched
    # the disk has room again: the next record heals the log; the latch holds until a reset.
    # The plant's report of the halt could not be recorded while the disk was full (the gate
    # then keeps its own rule): it is made again now, and recorded
    gate.completed(gate.spec.task.halt, at=d.time)
    later = done(gate, gate.check({**READY, **gate.controlled}, insert))
    assert not later.allowed and later.reasons[0].code == "awaiting-reset"
    assert log.healthy
    gate.reset(operator="op", reason="disk replaced")
    assert done(gate, gate.check({**READY, **gate.controlled}, insert)).allowed
    gate.close()
    records = whole_records(path)
    assert verify_log(path).ok
    lost = [r for r in records if r["kind"] == "unrecorded"]
    assert len(lost) == 1 and (lost[0]["from"], lost[0]["seq"]) == (2, 4)
    assert "No space left" in lost[0]["error"]
    assert [r["decision"]["allowed"] for r in records if r["kind"] == "decision"] == [
        True,
        False,
        True,
    ]


def test_a_full_disk(tmp_path: Path) -> None:
    # a real limit on the file's size: the kernel writes short, then refuses (EFBIG)
    path = tmp_path / "audit.jsonl"
    events: list[dict[str, Any]] = []
    proc = writer(path, False, 7, 400, "30000")
    reader = drain(proc, events)
    assert proc.wait(30) == 0
    reader.join(5)
    assert events[-1]["kind"] == "done"
    seen = [e for e in events if e["kind"] in ("decision", "reset")]
    assert any(e.get("audit_failed") for e in seen), "the limit was never reached"
    assert path.stat().st_size <= 30000
    assert_log_holds(path, seen)
    assert verify_log(path).ok  # no torn record: every short write was cut back
