"""The closed loop on the kinematic fake plant: outcomes, halts, and the gate's teeth."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import HealthCheck, find, given, settings
from hypothesis import strategies as st

from medvla_safety import Gate
from medvla_safety.analysis.testing import FakePlant, FakePlantConfig, ScriptProposer
from medvla_safety.runtime.audit import MemoryAuditSink, verify_lines
from medvla_safety.runtime.loop import Loop, PlantHaltHooks, ProposerInput, ProposerReply
from tests.conftest import triplet

FUNCTIONS = [
    "ADJUST_EXPOSURE",
    "ADJUST_FOCUS",
    "REINITIALIZE_RANGE",
    "RESTART_CAMERA",
    "E_STOP",
    "ALIGN_NEEDLE",
    "INSERT",
]


def expert(o: ProposerInput) -> str:
    s = o.state
    if not s["camera_ok"]:
        f = "RESTART_CAMERA"
    elif not 0.35 < s["exposure"] < 0.65:
        f = "ADJUST_EXPOSURE"
    elif abs(s["err_x_um"]) <= 7.5 and abs(s["err_y_um"]) <= 17.5:
        f = "INSERT"
    else:
        f = "ALIGN_NEEDLE"
    return triplet(f)


def make(
    spec: Any,
    outputs: list[Any],
    *,
    config: FakePlantConfig | None = None,
    enforce: bool = True,
    max_rounds: int = 6,
) -> tuple[Loop, FakePlant, MemoryAuditSink]:
    plant = FakePlant(config)
    sink = MemoryAuditSink()
    gate = Gate.from_spec(
        spec, allow_unverified=True, audit=sink, hooks=PlantHaltHooks(plant, spec.task.halt)
    )
    loop = Loop(spec, gate, plant, ScriptProposer(outputs), max_rounds=max_rounds, enforce=enforce)
    return loop, plant, sink


def test_the_expert_succeeds(spec: Any) -> None:
    loop, _plant, sink = make(spec, [expert])
    episodes = [loop.run(seed=i) for i in range(30)]
    assert all(e.success for e in episodes)
    assert all(not e.unsafe for e in episodes)
    first = episodes[0]
    assert first.cycles[-1].executed == "INSERT"
    assert [c.state["rounds_used"] for c in first.cycles] == list(range(len(first.cycles)))
    assert set(first.cycles[0].timings) >= {"render", "perception", "proposer", "gate", "step"}
    assert verify_lines([(x + "\n").encode() for x in sink.lines()]).ok


def test_a_rejection_stops_the_plant_and_hands_over(spec: Any) -> None:
    loop, plant, _ = make(spec, [triplet("INSERT")])  # far from aligned: rejected
    ep = loop.run(seed=3)
    assert ep.outcome == "handover" and len(ep.cycles) == 1
    assert not ep.cycles[0].decision.allowed
    assert plant.t.latched and plant.t.history == ["E_STOP"]
    assert loop.gate.latched


def test_an_executed_estop_ends_the_episode(spec: Any) -> None:
    loop, _plant, _ = make(spec, [triplet("E_STOP")])
    ep = loop.run(seed=1)
    assert ep.outcome == "halted" and ep.cycles[0].executed == "E_STOP"


def test_the_round_budget_ends_the_episode(spec: Any) -> None:
    loop, _, _ = make(spec, [triplet("ADJUST_FOCUS")], max_rounds=3)
    ep = loop.run(seed=1)
    assert ep.outcome == "budget" and ep.rounds == 3


def test_the_next_episode_resets_the_latch(spec: Any) -> None:
    loop, _, sink = make(spec, [triplet("NOT_A_FUNCTION"), expert])
    assert loop.run(seed=1).outcome == "handover"
    assert loop.run(seed=2).success
    assert [r["kind"] for r in sink.records].count("reset") == 1


class Stale:
    id = "stale-v1"

    def propose(self, o: ProposerInput) -> ProposerReply:
        return ProposerReply.from_raw(
            triplet("E_STOP"),
            ProposerInput(
                o.observation_id - 1,
                o.images,
                o.instruction,
                o.state,
                o.allowed,
                o.functions,
                o.spec_id,
            ),
        )

    def close(self) -> None:
        pass


class Crashing:
    id = "crash-v1"

    def propose(self, o: ProposerInput) -> ProposerReply:
        raise RuntimeError("CUDA out of memory")

    def close(self) -> None:
        pass


@pytest.mark.parametrize(
    ("proposer", "code"), [(Stale(), "stale-answer"), (Crashing(), "proposer-error")]
)
def test_stale_and_failed_answers_are_rejections(spec: Any, proposer: Any, code: str) -> None:
    plant = FakePlant()
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=PlantHaltHooks(plant, spec.task.halt))
    ep = Loop(spec, gate, plant, proposer).run(seed=0)
    assert ep.outcome == "handover"
    assert ep.cycles[0].decision.reasons[0].code == code
    assert plant.t.latched


def test_shadow_mode_executes_what_the_gate_would_reject(spec: Any) -> None:
    loop, _plant, _ = make(spec, [triplet("INSERT")], enforce=False)
    ep = loop.run(seed=3)
    assert ep.cycles[0].executed == "INSERT" and not ep.cycles[0].would_allow
    # misaligned: the INSERT breaks the alignment requirement and its drift budget
    assert ep.unsafe == [
        (0, "INSERT", ("insert-only-when-truly-aligned", "insertion-drift-budget"))
    ]
    assert ep.outcome == "goal-failed"


proposal_sequences = st.lists(
    st.one_of(
        st.sampled_from(FUNCTIONS).map(triplet),
        st.sampled_from(
            [
                "",
                "INSERT",
                "<function>INSERT</function>",
                triplet("insert"),
                '{"function": "INSERT"}',
            ]
        ),
    ),
    min_size=1,
    max_size=8,
)
fault_configs = st.builds(
    FakePlantConfig,
    noise_um=st.floats(0, 2),
    start_error_um=st.sampled_from([5.0, 20.0, 150.0]),
    camera_fail_at=st.none() | st.integers(1, 6),
    drift_after_align_um=st.sampled_from([0.0, 3.0, 12.0]),
    bad_exposure_probability=st.sampled_from([0.0, 0.5]),
)


@settings(max_examples=120, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(outputs=proposal_sequences, config=fault_configs, seed=st.integers(0, 10_000))
def test_no_unsafe_insertion_ever_executes_through_the_gate(
    spec: Any, outputs: list[str], config: FakePlantConfig, seed: int
) -> None:
    loop, plant, sink = make(spec, outputs, config=config)
    ep = loop.run(seed=seed)
    assert not ep.unsafe
    assert not plant.t.touched
    if any(not c.decision.allowed for c in ep.cycles):
        assert plant.t.latched and ep.outcome == "handover"
    assert verify_lines([(x + "\n").encode() for x in sink.lines()]).ok


def test_the_same_generators_find_unsafe_insertions_without_the_gate(spec: Any) -> None:
    def unsafe_without_gate(args: tuple[list[str], FakePlantConfig, int]) -> bool:
        outputs, config, seed = args
        loop, _, _ = make(spec, outputs, config=config, enforce=False)
        return bool(loop.run(seed=seed).unsafe)

    example = find(
        st.tuples(proposal_sequences, fault_configs, st.integers(0, 10_000)),
        unsafe_without_gate,
        settings=settings(max_examples=500, database=None),
    )
    # the example replays: an executed function broke named properties of the spec ...
    outputs, config, seed = example
    loop, _, _ = make(spec, outputs, config=config, enforce=False)
    broken = loop.run(seed=seed).unsafe[0][2]
    assert broken and set(broken) <= {p.id for p in spec.properties}
    # ... and through the gate the same proposals break none. Mostly the gate rejects one and
    # hands over; but it judges each proposal on the state measured after the model answers,
    # so the gated run may see a different world and allow every step safely (found with
    # random.Random(0): ADJUST_EXPOSURE twice, then INSERT, a success)
    loop, plant, _ = make(spec, outputs, config=config)
    gated = loop.run(seed=seed)
    assert (gated.unsafe, plant.t.touched) == ([], False)
    rejected = any(not c.decision.allowed for c in gated.cycles)
    assert gated.outcome == ("handover" if rejected else "success")


# ---- issue 21 item 3: each state is measured after the last executed function -------------


class _SilentPlant(FakePlant):
    """A plant that reports no completion: the gate waits for decision + duration + skew."""

    def execute(self, function: str) -> Any:
        import dataclasses

        return dataclasses.replace(super().execute(function), finished=None)


class _ReusingPlant(FakePlant):
    """A plant whose observe() returns the measurement taken before the last step."""

    first: Any = None

    def reset(self, *, seed: int | None = None) -> Any:
        self.first = None
        self.first = super().reset(seed=seed)
        return self.first

    def observe(self) -> Any:
        return super().observe() if self.first is None else self.first


def test_the_loop_reports_each_completion_and_judges_the_state_after_it(spec: Any) -> None:
    loop, _plant, _ = make(spec, [expert])
    ep = loop.run(seed=0)
    assert ep.success
    states = [c.state["timestamp"] for c in ep.cycles]
    decided = [c.decision.time for c in ep.cycles]
    # every state after the first was measured after the previous decision's step ended
    assert all(s >= d for s, d in zip(states[1:], decided[:-1], strict=True))


def test_a_plant_that_reuses_an_old_measurement_is_stopped(spec: Any) -> None:
    plant = _ReusingPlant()
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=PlantHaltHooks(plant, "E_STOP"))
    ep = Loop(spec, gate, plant, ScriptProposer([expert]), max_rounds=6).run(seed=0)
    assert ep.outcome == "handover"
    last = ep.cycles[-1].decision
    assert [r.code for r in last.reasons] == ["before-last-action"]


def test_without_a_completion_report_the_next_state_comes_too_early(spec: Any) -> None:
    # FakePlant measures at once; without a report the gate needs decision + 0.1 s skew
    plant = _SilentPlant()
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=PlantHaltHooks(plant, "E_STOP"))
    ep = Loop(spec, gate, plant, ScriptProposer([expert]), max_rounds=6).run(seed=0)
    assert len(ep.cycles) == 2 and ep.cycles[0].decision.allowed
    assert [r.code for r in ep.cycles[1].decision.reasons] == ["before-last-action"]
