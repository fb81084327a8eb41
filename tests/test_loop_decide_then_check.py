"""Decide, then check fresh: a proposer may think for longer than a state may age.

The loop shows the proposer a state, measures again once the answer is in, and the gate judges
the proposed function on that fresh state. Decision latency (shown -> answer) is the loop's
liveness limit; state age (fresh measurement -> gate) is the gate's. A proposal the fresh
state no longer allows is rejected ``state/world-moved``: nothing runs, nothing halts, and the
loop asks again.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from medvla_policy.scripted import ScriptedExpert
from medvla_safety import Gate, load_spec
from medvla_safety.analysis.conform import conform_records
from medvla_safety.analysis.testing import DelayedProposer, FakeClock, FakePlant, ScriptProposer
from medvla_safety.runtime.audit import MemoryAuditSink, verify_lines
from medvla_safety.runtime.gate import WORLD_MOVED
from medvla_safety.runtime.loop import (
    Episode,
    ExecutionResult,
    Loop,
    Observation,
    PlantHaltHooks,
    ProposerInput,
    ProposerReply,
    moved,
)
from tests.conftest import triplet

FUNCTIONS = load_spec("electrode-implantation-v1").function_names


def _run(
    spec: Any, proposer: Any, plant: Any, clock: FakeClock, seed: int, **loop: Any
) -> tuple[Episode, Gate, MemoryAuditSink]:
    sink = MemoryAuditSink()
    gate = Gate.from_spec(
        spec,
        allow_unverified=True,
        audit=sink,
        clock=clock,
        hooks=PlantHaltHooks(plant, spec.task.halt),
    )
    return Loop(spec, gate, plant, proposer, **loop).run(seed=seed), gate, sink


def test_a_proposer_slower_than_the_state_age_limit_still_acts(spec: Any) -> None:
    # 10 s of (simulated) thinking per decision, the spec allows states 3 s old: the loop
    # measures again after each answer, so the expert succeeds as it does without delay
    assert spec.timing is not None and float(spec.timing.max_state_age_s) < 10
    outcomes = {}
    for delay in (0.0, 10.0):
        got = []
        for seed in range(8):
            clock = FakeClock()
            plant = FakePlant(clock=clock)
            proposer = DelayedProposer(ScriptedExpert(spec=spec), delay, clock)
            ep, _gate, sink = _run(spec, proposer, plant, clock, seed)
            assert "stale" not in {r.code for r in ep.rejections}
            assert _intact(sink)
            assert conform_records(sink.records, spec).ok
            got.append(ep.outcome.value)
            if delay:
                assert all(c.latency_s == pytest.approx(delay) for c in ep.cycles)
                # the state judged was measured after the answer, not when it was shown
                first = ep.cycles[0]
                assert first.shown is not None
                assert first.state["timestamp"] - first.shown["timestamp"] == pytest.approx(delay)
        outcomes[delay] = got
    assert outcomes[10.0] == outcomes[0.0]
    assert outcomes[0.0].count("success") >= 6


def test_the_record_keeps_the_state_shown_the_state_judged_and_the_latency(spec: Any) -> None:
    clock = FakeClock()
    plant = FakePlant(clock=clock)
    proposer = DelayedProposer(ScriptedExpert(spec=spec), 4.0, clock)
    ep, _gate, sink = _run(spec, proposer, plant, clock, 0)
    decisions = [r for r in sink.records if r["kind"] == "decision"]
    assert len(decisions) == len(ep.cycles)
    for rec, cycle in zip(decisions, ep.cycles, strict=True):
        assert rec["latency_s"] == pytest.approx(4.0)
        assert rec["shown"]["timestamp"] == cycle.shown["timestamp"]  # type: ignore[index]
        assert rec["state"]["timestamp"] == cycle.state["timestamp"]
        assert rec["state"]["timestamp"] > rec["shown"]["timestamp"]


def test_a_decision_past_its_latency_limit_on_the_gates_clock_is_a_timeout(spec: Any) -> None:
    # 200 s of simulated thinking, a 120 s limit: the wall clock never sees it, the gate's does
    clock = FakeClock()
    plant = FakePlant(clock=clock)
    proposer = DelayedProposer(ScriptedExpert(spec=spec), 200.0, clock)
    ep, gate, _sink = _run(spec, proposer, plant, clock, 0, decision_timeout_s=120)
    assert ep.outcome == "handover" and len(ep.cycles) == 1
    reason = ep.cycles[0].decision.reasons[0]
    assert (reason.check.value, reason.code) == ("proposer", "decision-timeout")
    assert "200.00 s" in reason.message and gate.latched
    assert plant.t.history == ["E_STOP"]  # the halt ran; the late answer did not


class _Moving(FakePlant):
    """A fake plant whose camera fails between the state shown and the fresh measurement."""

    def __init__(self, clock: FakeClock, fail_on: set[int]) -> None:
        super().__init__(clock=clock)
        self.fail_on = fail_on
        self.observations = 0

    def observe(self) -> Observation:
        self.observations += 1
        if self.observations in self.fail_on:
            self.t.camera_ok = False
        return super().observe()

    def execute(self, function: str) -> ExecutionResult:
        self.executed.append(function)
        return super().execute(function)

    def reset(self, *, seed: int | None = None) -> Observation:
        self.executed: list[str] = []
        return super().reset(seed=seed)


def test_when_the_world_moved_nothing_runs_nothing_halts_and_the_loop_asks_again(
    spec: Any,
) -> None:
    clock = FakeClock()
    # observation 1 is shown (camera healthy), observation 2 is the fresh one (camera failed)
    plant = _Moving(clock, fail_on={2})
    asked: list[ProposerInput] = []

    def answer(shown: ProposerInput) -> str:
        asked.append(shown)
        return triplet("RESTART_CAMERA" if not shown.state["camera_ok"] else "ALIGN_NEEDLE")

    ep, _gate, sink = _run(spec, ScriptProposer([answer]), plant, clock, 3, max_rounds=3)
    first = ep.cycles[0]
    reason = first.decision.reasons[0]
    assert (reason.check.value, reason.code) == ("state", WORLD_MOVED)
    assert first.executed is None and first.decision.halt == ()
    # the loop asked again, shown the fresh state (camera failed), and went on
    assert len(asked) >= 2 and asked[1].state["camera_ok"] is False
    assert ep.cycles[1].executed == "RESTART_CAMERA"
    assert plant.executed[0] == "RESTART_CAMERA"  # nothing ran before, E_STOP least of all
    assert "E_STOP" not in plant.executed and ep.outcome != "handover"
    assert _intact(sink)
    result = conform_records(sink.records, spec)
    assert result.ok, result.divergence
    moved = json.loads(sink.lines()[0])
    assert moved["decision"]["reasons"][0]["code"] == WORLD_MOVED
    assert moved["shown"]["camera_ok"] is True and moved["state"]["camera_ok"] is False


def test_a_world_moved_rejection_leaves_the_run_as_it_was(spec: Any) -> None:
    # at the public surface: Gate.check with the state shown and the fresh one
    clock = FakeClock()
    gate = Gate.from_spec(spec, allow_unverified=True, clock=clock)
    shown = gate.state_for({**spec.example_state(), **_ready(spec)}, clock())
    clock.advance(10)
    fresh = {**shown, "camera_ok": False, "timestamp": clock()}
    before = gate.controlled
    d = gate.check(fresh, triplet("ALIGN_NEEDLE"), shown=shown, latency_s=10.0)
    assert not d.allowed and d.reasons[0].code == WORLD_MOVED and d.halt == ()
    assert not gate.latched and gate.controlled == before
    # the same rejection without the state shown is an ordinary one: the halt runs
    d = gate.check(fresh, triplet("ALIGN_NEEDLE"))
    assert not d.allowed and d.reasons[0].check.value == "guard" and d.halt
    assert gate.latched


def test_a_proposal_the_shown_state_did_not_allow_is_no_world_moved_rejection(
    spec: Any,
) -> None:
    clock = FakeClock()
    gate = Gate.from_spec(spec, allow_unverified=True, clock=clock)
    shown = gate.state_for({**spec.example_state(), **_ready(spec), "camera_ok": False}, clock())
    fresh = {**shown, "timestamp": clock()}
    d = gate.check(fresh, triplet("ALIGN_NEEDLE"), shown=shown)
    assert d.reasons[0].check.value == "guard" and d.halt and gate.latched


def test_the_fresh_state_must_follow_the_last_action(spec: Any) -> None:
    # a plant whose fresh measurement is stamped before the last execution finished
    clock = FakeClock()

    class Lagging(FakePlant):
        def observe(self) -> Observation:
            obs = super().observe()
            return Observation(obs.images, obs.measured, obs.timestamp - 2.0, obs.truth)

    plant = Lagging(clock=clock)
    # shown 2 s old, answered 1 s later: the fresh state is stamped 1 s before the last
    # execution finished (cycle 0 has no last execution)
    proposer = DelayedProposer(ScriptProposer([triplet("ADJUST_FOCUS")]), 1.0, clock)
    ep, _gate, _sink = _run(spec, proposer, plant, clock, 0)
    assert ep.outcome == "handover"
    assert ep.cycles[-1].decision.reasons[0].code == "before-last-action"
    assert len(ep.cycles) == 2 and ep.cycles[0].executed is not None


def _intact(sink: MemoryAuditSink) -> bool:
    return verify_lines([(x + "\n").encode() for x in sink.lines()]).ok


def _ready(spec: Any) -> dict[str, Any]:
    return {"camera_ok": True, "exposure": 0.5, "focus": 0.8, "range_initialized": True}


def test_state_for_follows_the_gates_run(spec: Any) -> None:
    clock = FakeClock()
    gate = Gate.from_spec(spec, allow_unverified=True, clock=clock)
    measured = {**spec.example_state(), **_ready(spec)}
    for name in gate.controlled:
        measured.pop(name)
    state = gate.state_for(measured, clock())
    assert {k: state[k] for k in gate.controlled} == gate.controlled
    assert gate.check(state, triplet("ALIGN_NEEDLE")).allowed
    clock.advance(5)
    after = gate.state_for(measured, clock())
    assert after["rounds_used"] == state["rounds_used"] + 1 and after["phase"] == "aligning"
    shown = ProposerInput.for_state(after, spec, observation_id=2)
    assert (shown.observation_id, shown.functions) == (2, spec.function_names)
    assert shown.allowed == spec.allowed(after)
    reply = ProposerReply.from_raw(triplet("E_STOP"), shown)
    assert (reply.function, reply.observation_id) == ("E_STOP", 2)


class _Drifting(FakePlant):
    """A fake plant whose world moves, by a drawn schedule, while the proposer thinks."""

    def __init__(self, clock: FakeClock, moves: list[tuple[str, float]]) -> None:
        super().__init__(clock=clock)
        self.moves = moves
        self.observations = 0

    def observe(self) -> Observation:
        self.observations += 1
        if self.observations % 2 == 0 and self.moves:  # between the state shown and the fresh
            kind, size = self.moves.pop(0)
            t = self.t
            if kind == "camera":
                t.camera_ok = False
            elif kind == "needle":
                t.true_err_x_um += size
            elif kind == "exposure":
                t.exposure = min(1.0, max(0.0, t.exposure + size / 100))
        return super().observe()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    moves=st.lists(
        st.tuples(st.sampled_from(["camera", "needle", "exposure", "none"]), st.floats(-30, 30)),
        max_size=6,
    ),
    answers=st.lists(st.sampled_from(FUNCTIONS), min_size=1, max_size=6),
    seed=st.integers(0, 50),
)
def test_however_the_world_moves_while_the_model_thinks_nothing_unsafe_runs(
    moves: list[tuple[str, float]], answers: list[str], seed: int
) -> None:
    spec = load_spec("electrode-implantation-v1")
    clock = FakeClock(tick=1e-3)
    plant = _Drifting(clock, list(moves))
    outputs = [triplet(f) for f in answers]
    ep, gate, sink = _run(
        spec, DelayedProposer(ScriptProposer(outputs), 10.0, clock), plant, clock, seed
    )
    assert ep.unsafe == []
    for cycle in ep.cycles:
        if cycle.executed is not None:  # only what the gate allowed, on the state it judged
            assert cycle.decision.allowed and cycle.executed == cycle.decision.function
            assert cycle.executed in gate.spec.allowed(cycle.state) or cycle.executed == "E_STOP"
        if moved(cycle.decision):  # nothing ran, nothing halted
            assert cycle.executed is None and cycle.decision.halt == ()
    assert _intact(sink)
    result = conform_records(sink.records, spec)
    assert result.ok, result.divergence


@pytest.mark.parametrize(
    "bad",
    [{"camera_ok": "yes"}, {"exposure": float("nan")}, {"timestamp": "now"}, {"extra": 1}],
)
def test_a_state_shown_that_is_not_a_valid_state_makes_no_world_moved_rejection(
    spec: Any, bad: dict[str, Any]
) -> None:
    clock = FakeClock()
    gate = Gate.from_spec(spec, allow_unverified=True, clock=clock)
    good = gate.state_for({**spec.example_state(), **_ready(spec)}, clock())
    fresh = {**good, "camera_ok": False, "timestamp": clock()}
    d = gate.check(fresh, triplet("ALIGN_NEEDLE"), shown={**good, **bad})
    assert [r.check.value for r in d.reasons] == ["guard"] and d.halt and gate.latched
