"""``audit verify`` at the command line: every kind of problem, where it is, what is intact.

Each case changes a five-record log and checks the JSON report: the problem's kind, line and
sequence number and how many records before it verified (surviving mutants of verify.py).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety import Gate
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.audit import GENESIS, canonical, seal
from tests.audit.test_log import write_log
from tests.conftest import ready_state, triplet

runner = CliRunner()
Lines = list[str]


def resealed(records: list[dict[str, Any]]) -> Lines:
    """The records chained again from the start (a consistent chain of altered records)."""
    out, prev = [], GENESIS
    for rec in records:
        sealed = seal({k: v for k, v in rec.items() if k not in ("hash", "prev")}, prev)
        prev = sealed["hash"]
        out.append(canonical(sealed))
    return out


def with_seqs(*seqs: int) -> Callable[[Lines], Lines]:
    def change(lines: Lines) -> Lines:
        records = [json.loads(x) for x in lines]
        for rec, seq in zip(records, seqs, strict=False):
            rec["seq"] = seq
        return resealed(records)

    return change


CASES: list[tuple[str, Callable[[Lines], Lines], tuple[str, int, int | None, int], str]] = [
    ("empty-line", lambda ls: [*ls[:2], "", *ls[2:]], ("malformed", 3, None, 2), "empty line"),
    ("not-json", lambda ls: [*ls[:2], "{oops", *ls[2:]], ("malformed", 3, None, 2), "not valid"),
    ("no-hash", lambda ls: [*ls[:2], '{"a":1}', *ls[2:]], ("malformed", 3, None, 2), "no hash"),
    (
        "nan",
        lambda ls: [ls[0], ls[1].replace('"time":2.0', '"time":NaN')],
        ("malformed", 2, None, 1),
        "not valid",
    ),
    ("deep", lambda ls: [ls[0], "[" * 100_000 + "]" * 100_000], ("malformed", 2, None, 1), "JSON"),
    ("first-gone", lambda ls: ls[1:], ("missing", 1, 2, 0), "does not start"),
    ("one-gone", lambda ls: [*ls[:2], *ls[3:]], ("missing", 3, 4, 2), "3..3 are missing"),
    (
        "duplicated",
        lambda ls: [*ls[:3], ls[2], *ls[3:]],
        ("reordered", 4, 3, 3),
        "chained after line 2",
    ),
    ("seq-repeated", with_seqs(1, 2, 2, 3, 4), ("reordered", 3, 2, 2), "sequence 2 where 3"),
    ("seq-skips", with_seqs(1, 2, 5, 6, 7), ("missing", 3, 5, 2), "sequence 5 where 3"),
    (
        "rehashed",
        lambda ls: [
            *resealed([json.loads(x) for x in ls[:2]])[:1],
            resealed([json.loads(ls[0]), {**json.loads(ls[1]), "time": 9.0}])[1],
            *ls[2:],
        ],
        ("altered", 2, 2, 1),
        "hash recomputed",
    ),
]


@pytest.mark.parametrize(
    ("change", "expected", "why"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_each_problem_is_reported_where_it_is(
    tmp_path: Path,
    change: Callable[[Lines], Lines],
    expected: tuple[str, int, int | None, int],
    why: str,
) -> None:
    p = tmp_path / "a.jsonl"
    write_log(p)
    p.write_text("".join(line + "\n" for line in change(p.read_text().splitlines())))
    r = runner.invoke(app, ["audit", "verify", str(p), "--format", "json"])
    assert r.exit_code == 1, r.output
    body = json.loads(r.stdout)
    problem = body["problem"]
    assert (problem["kind"], problem["line"], problem["sequence"], body["records"]) == expected
    assert why in problem["message"] and body["ok"] is False
    table = runner.invoke(app, ["audit", "verify", str(p)])
    text = " ".join(table.output.split())
    assert table.exit_code == 1 and "BROKEN" in text
    assert f"{expected[0]} record at line {expected[1]}" in text
    assert f"{expected[3]} records before it are intact" in text


def test_an_intact_log_reports_its_counts(tmp_path: Path, spec: Any) -> None:
    p = tmp_path / "audit.jsonl"
    times = iter([10.0, 11.0, 12.0, 13.0])
    gate = Gate.from_spec(spec, allow_unverified=True, audit=p, clock=lambda: next(times))
    gate.check(ready_state(timestamp=10.0), triplet("ALIGN_NEEDLE"))
    gate.check(ready_state(**gate.controlled, timestamp=11.0, camera_ok=False), triplet("INSERT"))
    gate.reset(operator="op", reason="checked")
    gate.check(ready_state(**gate.controlled, timestamp=13.0), triplet("E_STOP"))
    gate.close()
    r = runner.invoke(app, ["audit", "verify", str(p), "--format", "json"])
    assert r.exit_code == 0
    body = json.loads(r.stdout)
    assert body["ok"] is True and body["problem"] is None
    assert (body["records"], body["allowed"], body["rejected"], body["resets"]) == (4, 2, 1, 1)
    assert (body["first_time"], body["last_time"], body["repairs"]) == (10.0, 13.0, 0)
    assert body["kinds"] == {"decision": 3, "reset": 1}
    assert body["specs"] == [f"{spec.id} {spec.version} {spec.sha256[:12]}"]
    table = runner.invoke(app, ["audit", "verify", str(p)])
    assert "4 records intact (2 allowed, 1 rejected, 1 resets)" in " ".join(table.output.split())
