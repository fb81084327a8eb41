"""What a record keeps of what the gate was given: bounded, safe, and exactly as documented
(surviving mutants of records.py and of the log's failure paths, benchmarks/mutation_kernel.py).
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.runtime.audit import JsonlAuditLog, MemoryAuditSink, json_safe, verify_log
from medvla_safety.runtime.audit.records import MAX_ITEMS, render
from tests.audit.workload import QuietHooks
from tests.conftest import ready_state, triplet


def nested(depth: int, inner: object) -> object:
    out = inner
    for _ in range(depth):
        out = [out]
    return out


def test_containers_keep_64_items_and_count_the_rest() -> None:
    d = render({f"k{i}": i for i in range(MAX_ITEMS + 6)})
    assert len(d) == MAX_ITEMS + 1 and d["$more"] == 6 and d["k63"] == 63
    for seq in (list(range(MAX_ITEMS + 6)), tuple(range(MAX_ITEMS + 6))):
        r = render(seq)
        assert r[:MAX_ITEMS] == list(range(MAX_ITEMS)) and r[MAX_ITEMS] == {"$more": 6}
    assert render(list(range(MAX_ITEMS))) == list(range(MAX_ITEMS))  # no marker when it fits


def test_nesting_is_cut_at_six_levels_and_limits_reach_every_level() -> None:
    assert render(nested(6, 1)) == nested(6, 1)  # a scalar is kept at any depth
    assert render(nested(7, 1)) == nested(6, {"$type": "list", "$depth": 6})
    assert render({"a": {"b": [1]}}, depth=5) == {"a": {"$type": "dict", "$depth": 6}}
    deep = render({"a": ["x" * 10]}, limit=4)
    assert deep["a"][0]["$truncated"] == "xxxx" and deep["a"][0]["$length"] == 10
    assert render({"a": "x" * 10}, limit=4)["a"]["$length"] == 10


def test_keys_and_huge_ints_are_rendered_safely() -> None:
    long_key = "k" * 201
    r = render({long_key: 1, "k" * 200: 2, 7: 3})
    assert r["k" * 200] == 2 and r["$key:7"] == 3
    assert any(k.startswith("$key:") and len(k) < 220 for k in r if k != "$key:7")
    assert render(10**60) == 10**60
    big = render(10**60 + 1)
    assert big["$type"] == "int" and big["$repr"] == str(10**60 + 1)
    assert render(object())["$repr"].startswith("<object object")


def test_json_safe_cuts_deep_nesting_at_twenty_levels() -> None:
    assert json_safe(nested(20, 1)) == nested(20, 1)
    assert json_safe(nested(21, 1)) == nested(21, {"$repr": "…"})


def test_a_proposal_is_kept_whole_up_to_four_times_its_cap(spec: Any) -> None:
    sink = MemoryAuditSink()
    gate = Gate.from_spec(spec, allow_unverified=True, audit=sink, hooks=QuietHooks())
    raw = triplet("E_STOP", think="t" * 6000)  # over the 4096 of a state value, under the cap
    assert gate.check(ready_state(), raw).allowed
    assert sink.records[-1]["proposal"] == raw
    gate.check(ready_state(**gate.controlled), "x" * 40_000)  # over 4 x 8192: truncated
    stored = sink.records[-1]["proposal"]
    assert stored["$length"] == 40_000 and len(stored["$truncated"]) == 4 * 8192


def test_reset_and_restart_records(spec: Any) -> None:
    sink = MemoryAuditSink()
    gate = Gate.from_spec(spec, allow_unverified=True, audit=sink, hooks=QuietHooks())
    gate.check(ready_state(), triplet("NOT_A_FUNCTION"))
    gate.reset(operator="op", reason="checked")
    gate.restart(operator="op", reason="next patient")
    reset, restart = sink.records[1], sink.records[2]
    assert "restart" not in reset and restart["restart"] is True
    assert reset["controlled"] == {"phase": "preparing", "inserted": False, "rounds_used": 1}
    assert restart["controlled"] == gate.controlled == {**reset["controlled"], "rounds_used": 0}
    assert reset["cleared"][0]["code"] == "unknown-function" and restart["cleared"] == []


def test_a_failed_cut_back_is_healed_before_the_next_record(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """_truncate_back and _heal: the partial record stays when ftruncate fails; the next
    append cuts it, records the lost sequence number (with its time), then writes."""
    p = tmp_path / "a.jsonl"
    log = JsonlAuditLog(p)
    log.append({"seq": 1, "kind": "note"})
    size = p.stat().st_size
    real = os.write

    def partial(fd: int, data: bytes) -> int:
        real(fd, data[:9])
        raise OSError(errno.ENOSPC, "No space left on device")

    def no_truncate(fd: int, length: int) -> None:
        raise OSError(errno.EIO, "injected ftruncate failure")

    with monkeypatch.context() as m:
        m.setattr(os, "write", partial)
        m.setattr(os, "ftruncate", no_truncate)
        with pytest.raises(Exception, match="cannot write audit log"):
            log.append({"seq": 2, "kind": "note"})
    assert p.stat().st_size == size + 9 and not log.healthy  # the partial record is still there
    log.append({"seq": 3, "kind": "note"})
    log.close()
    records = [json.loads(x) for x in p.read_text().splitlines()]
    assert [(r["kind"], r["seq"]) for r in records] == [("note", 1), ("unrecorded", 2), ("note", 3)]
    assert records[1]["from"] == 2 and isinstance(records[1]["time"], float)
    assert "No space left" in records[1]["error"]
    assert verify_log(p).ok


def test_an_unreadable_log_is_reported(tmp_path: Path) -> None:
    r = verify_log(tmp_path / "missing.jsonl")
    assert not r.ok and r.records == 0 and r.problem is not None
    assert (r.problem.kind, r.problem.line, r.problem.sequence) == ("unreadable", 0, None)
    assert "cannot read" in r.problem.message
