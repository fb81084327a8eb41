"""A seeded stream of decisions and resets through a gate with a JSONL log, for crash tests.

Run as a writer process (``python -m tests.audit.workload LOG FSYNC SEED N [FSIZE [EVERY]]``:
FSIZE a file-size limit, 0 for none; EVERY signs the log with :data:`KEY` and checkpoints it
every that many records) it prints
one JSON line per decision *after* the gate returned it, so a test that kills the process knows
exactly which decisions a caller saw. :func:`assert_log_holds` checks a log against them.
"""

from __future__ import annotations

import json
import random
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from medvla_safety import Gate
from medvla_safety.errors import AuditError
from medvla_safety.runtime.audit import JsonlAuditLog, verify_log
from medvla_safety.runtime.gate import Reason
from tests.conftest import ready_state

SPEC = Path(__file__).resolve().parents[2] / "specs" / "electrode_implantation.yaml"
NOW = 1000.0
READY: dict[str, Any] = ready_state(timestamp=NOW)
FUNCTIONS = ("INSERT", "ALIGN_NEEDLE", "E_STOP", "ADJUST_FOCUS", "NOT_A_FUNCTION")
KEY = b"crash-test-key-0123456789abcdef"


class QuietHooks:
    """Halt hooks that do nothing (the crash tests look at the log, not the robot)."""

    def e_stop(self, reasons: tuple[Reason, ...]) -> None:
        """Nothing to stop."""

    def self_check(self) -> bool:
        """Always passes."""
        return True

    def alarm(self, reasons: tuple[Reason, ...]) -> None:
        """Silent."""

    def handover(self, reasons: tuple[Reason, ...]) -> None:
        """Nobody to hand over to."""


def make_gate(log: JsonlAuditLog) -> Gate:
    """A gate on ``log`` with a fixed clock and quiet hooks."""
    from medvla_safety.runtime.gate import quiet_gate_log

    with quiet_gate_log():
        return Gate.from_spec(
            SPEC, allow_unverified=True, audit=log, hooks=QuietHooks(), clock=lambda: NOW
        )


def run(gate: Gate, n: int, seed: int, emit: Callable[[dict[str, Any]], None]) -> None:
    """``n`` seeded steps: decisions (allowed and rejected) and, when latched, resets."""
    rng = random.Random(seed)
    for _ in range(n):
        if gate.latched and rng.random() < 0.5:
            try:
                emit({"kind": "reset", "seq": gate.reset(operator="op", reason="crash test")})
            except AuditError:
                emit({"kind": "reset-failed"})
            continue
        state = dict(READY, exposure=rng.choice([0.5, 0.5, 0.9]))
        fn = rng.choice(FUNCTIONS)
        d = gate.check(state, f"<think>t</think><answer>a</answer><function>{fn}</function>")
        emit(
            {
                "kind": "decision",
                "seq": d.sequence,
                "allowed": d.allowed,
                "function": d.function,
                "audit_failed": any(r.check == "audit" for r in d.reasons),
            }
        )


def whole_records(path: Path) -> list[dict[str, Any]]:
    """The records of every whole line of the log (a torn last line is left out)."""
    data = path.read_bytes()
    return [json.loads(line) for line in data.split(b"\n")[:-1]]


def assert_log_holds(
    path: Path, seen: list[dict[str, Any]], key: bytes | None = None
) -> list[dict[str, Any]]:
    """The log verifies up to its last whole record and holds every decision a caller saw.

    A decision the gate rejected because it could not be recorded is not in the log as a
    decision (it never surfaces later); its sequence number is covered by an ``unrecorded``
    record when the log later healed. With ``key``, a log that ends without its closing
    checkpoint (a crash) is reported as truncated, naming its last checkpoint. Returns the
    whole records.
    """
    result = verify_log(path, key=key)
    records = whole_records(path)
    if not result.ok:
        assert result.problem is not None
        if result.problem.kind == "truncated":
            assert key is not None and result.records == len(records)
        else:
            assert result.problem.kind == "torn", result.problem
            assert result.problem.line == len(records) + 1
    assert result.records == len(records)
    by_seq: dict[int, dict[str, Any]] = {}
    for rec in records:
        if isinstance(rec.get("seq"), int):
            assert rec["seq"] not in by_seq or rec["kind"] == "unrecorded", rec
            by_seq[rec["seq"]] = rec
    unrecorded = {
        s for r in records if r.get("kind") == "unrecorded" for s in range(r["from"], r["seq"] + 1)
    }
    for event in seen:
        if event["kind"] == "reset":
            assert by_seq[event["seq"]]["kind"] == "reset"
        elif event["kind"] == "decision":
            rec = by_seq.get(event["seq"])
            if event["audit_failed"]:
                assert event["allowed"] is False
                assert rec is None or rec["kind"] == "unrecorded", (event, rec)
                assert rec is None or event["seq"] in unrecorded
            else:
                assert rec is not None and rec["kind"] == "decision", event
                assert rec["decision"]["allowed"] is event["allowed"], (event, rec)
                assert rec["decision"]["function"] == event["function"]
    return records


def main(argv: list[str]) -> None:
    """The writer process: open the log, run, print each decision once it is returned."""
    path, fsync, seed, n = Path(argv[0]), argv[1] == "1", int(argv[2]), int(argv[3])
    if len(argv) > 4 and int(argv[4]):  # a full disk: the file may not grow past this size
        import resource
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        limit = int(argv[4])
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    every = int(argv[5]) if len(argv) > 5 else 0
    log = JsonlAuditLog(
        path, fsync=fsync, key=KEY if every else None, checkpoint_every=every or None
    )
    gate = make_gate(log)

    def emit(event: dict[str, Any]) -> None:
        sys.stdout.write(json.dumps(event) + "\n")
        sys.stdout.flush()

    emit({"kind": "ready", "seq": gate.audit.last_sequence if gate.audit else 0})
    run(gate, n, seed, emit)
    gate.close()
    emit({"kind": "done"})


if __name__ == "__main__":
    main(sys.argv[1:])
