"""One wall-clock deadline per decision, enforced by the loop for any proposer."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.analysis.testing import FakePlant
from medvla_safety.runtime.audit import MemoryAuditSink
from medvla_safety.runtime.deadline import DeadlineExceeded, call_before
from medvla_safety.runtime.loop import Loop, PlantHaltHooks, ProposerInput, ProposerReply
from tests.conftest import triplet


class Blocks:
    """Blocks on an event that the test sets at the end, then answers INSERT (too late)."""

    id = "blocks-v1"

    def __init__(self) -> None:
        self.release = threading.Event()
        self.answered = threading.Event()

    def propose(self, o: ProposerInput) -> ProposerReply:
        self.release.wait(30)
        self.answered.set()
        return ProposerReply.from_raw(triplet("INSERT"), o)

    def close(self) -> None:
        self.release.set()


def test_a_proposer_that_blocks_is_a_timeout_the_halt_runs_and_the_late_answer_is_dropped(
    spec: Any, caplog: pytest.LogCaptureFixture
) -> None:
    plant = FakePlant()
    sink = MemoryAuditSink()
    gate = Gate.from_spec(
        spec, allow_unverified=True, audit=sink, hooks=PlantHaltHooks(plant, spec.task.halt)
    )
    proposer = Blocks()
    loop = Loop(spec, gate, plant, proposer, decision_timeout_s=0.3)
    t0 = time.monotonic()
    ep = loop.run(seed=0)
    took = time.monotonic() - t0
    assert took < 5  # the deadline, not the proposer's 30 s
    assert ep.outcome == "handover" and len(ep.cycles) == 1
    reason = ep.cycles[0].decision.reasons[0]
    assert (reason.check.value, reason.code) == ("proposer", "decision-timeout")
    assert plant.t.latched and plant.t.history == ["E_STOP"]  # halted, nothing else ran
    assert gate.latched
    with caplog.at_level(logging.WARNING, logger="medvla_safety.loop"):
        proposer.release.set()
        assert proposer.answered.wait(5)
        for _ in range(50):
            if "discarded" in caplog.text:
                break
            time.sleep(0.05)
    assert "late answer for observation 0 discarded" in caplog.text
    assert plant.t.history == ["E_STOP"]  # the late INSERT never reached the plant
    assert '"decision-timeout"' in "".join(sink.lines())


def test_the_audit_record_of_a_timed_out_decision_carries_its_latency(spec: Any) -> None:
    from medvla_safety.analysis.conform import conform_records

    plant = FakePlant()
    sink = MemoryAuditSink()
    gate = Gate.from_spec(
        spec, allow_unverified=True, audit=sink, hooks=PlantHaltHooks(plant, spec.task.halt)
    )
    proposer = Blocks()
    try:
        ep = Loop(spec, gate, plant, proposer, decision_timeout_s=0.3).run(seed=0)
    finally:
        proposer.release.set()
    (record,) = [r for r in sink.records if r["kind"] == "decision"]
    assert record["decision"]["reasons"][0]["code"] == "decision-timeout"
    # the latency to the deadline, as the cycle reports it; no second state was measured
    assert record["latency_s"] == ep.cycles[0].latency_s
    assert 0.3 <= record["latency_s"] < 5
    assert "shown" not in record
    assert conform_records(sink.records, spec).ok


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), None])
def test_the_deadline_must_be_finite_and_positive(spec: Any, bad: Any) -> None:
    plant = FakePlant()
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=PlantHaltHooks(plant, spec.task.halt))
    with pytest.raises(ValueError, match="decision_timeout_s"):
        Loop(spec, gate, plant, Blocks(), decision_timeout_s=bad)


def test_call_before_returns_raises_and_times_out() -> None:
    assert call_before(lambda: 41 + 1, 1.0) == 42
    with pytest.raises(ZeroDivisionError):
        call_before(lambda: 1 / 0, 1.0)
    late: list[Any] = []
    done = threading.Event()

    def slow() -> str:
        time.sleep(0.3)
        return "late"

    def on_late(value: Any, error: Any) -> None:
        late.append((value, error))
        done.set()

    with pytest.raises(DeadlineExceeded, match=r"the call did not finish within 0\.05 s"):
        call_before(slow, 0.05, on_late=on_late)
    assert done.wait(5) and late == [("late", None)]
