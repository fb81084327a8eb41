"""Hostile states, clocks, values, hooks and settings at the public surface.

One snapshot, exact types, the clock, safe records, halt hooks, configuration errors, and the
gate's own run (controlled variables, monitored assumptions, the latch after an executed
E_STOP)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

from medvla_safety import Gate
from medvla_safety.errors import GateConfigError
from medvla_safety.runtime.audit import MemoryAuditSink, verify_lines
from tests.conftest import done, ready_state, triplet
from tests.gate.test_gate import RecordingHooks

FAR = {"err_x_um": 400.0}  # INSERT must never pass with this


class Quiet(RecordingHooks):
    """Recording hooks that raise ``exc`` (by default KeyboardInterrupt) in ``raise_in``."""

    def __init__(self, raise_in: str | None = None, exc: type[BaseException] = KeyboardInterrupt):
        super().__init__()
        self.raise_in, self.exc = raise_in, exc

    def _step(self, name: str) -> None:
        self.calls.append(name)
        if name == self.raise_in:
            raise self.exc()


@pytest.fixture
def sink() -> MemoryAuditSink:
    return MemoryAuditSink()


@pytest.fixture
def gate(spec: Any, sink: MemoryAuditSink) -> Iterator[Gate]:
    g = Gate.from_spec(spec, allow_unverified=True, audit=sink, hooks=Quiet())
    yield g
    g.close()


# ---- one snapshot --------------------------------------------------------------------------
class Flipping(dict):  # type: ignore[type-arg]
    """A dict whose __getitem__ lies about err_x_um (and items() too)."""

    def __getitem__(self, key: str) -> Any:
        return 1.0 if key == "err_x_um" else super().__getitem__(key)


def test_a_lying_dict_subclass_never_gets_insert(gate: Gate, sink: MemoryAuditSink) -> None:
    d = gate.check(Flipping(ready_state(**FAR)), triplet("INSERT"))
    assert not d.allowed
    assert sink.records[-1]["state"]["err_x_um"] == 400.0  # the log shows what was judged


def test_a_mapping_whose_values_change_between_reads(gate: Gate, sink: MemoryAuditSink) -> None:
    from collections.abc import Mapping

    class Changing(Mapping[str, Any]):
        def __init__(self) -> None:
            self.base, self.reads = ready_state(), 0

        def __getitem__(self, key: str) -> Any:
            self.reads += 1
            return 400.0 if key == "err_x_um" and self.reads > 11 else self.base[key]

        def __iter__(self) -> Iterator[str]:
            return iter(self.base)

        def __len__(self) -> int:
            return len(self.base)

    d = gate.check(Changing(), triplet("INSERT"))
    rec = sink.records[-1]
    # whatever was read once is what was judged and recorded
    assert d.allowed == (abs(rec["state"]["err_x_um"]) <= 7.5)


def test_a_mapping_that_raises_is_a_recorded_rejection(gate: Gate, sink: MemoryAuditSink) -> None:
    from collections.abc import Mapping

    class Raising(Mapping[str, Any]):
        def __getitem__(self, key: str) -> Any:
            raise RuntimeError("no")

        def __iter__(self) -> Iterator[str]:
            raise RuntimeError("no")

        def __len__(self) -> int:
            return 11

        def __repr__(self) -> str:
            raise RuntimeError("no repr either")

    d = gate.check(Raising(), triplet("INSERT"))
    assert not d.allowed and d.reasons[0].code == "unreadable"
    assert sink.records[-1]["state"]["$unprintable"] == "RuntimeError"
    assert verify_lines([(x + "\n").encode() for x in sink.lines()]).ok


# ---- exact types ---------------------------------------------------------------------------
class LyingFloat(float):
    def __le__(self, other: object) -> bool:
        return True

    def __ge__(self, other: object) -> bool:
        return True

    def __abs__(self) -> float:
        return 0.0


class LyingBool(int):
    pass


@pytest.mark.parametrize(
    "change",
    [{"err_x_um": LyingFloat(400.0)}, {"rounds_used": LyingBool(0)}, {"timestamp": LyingFloat(1)}],
)
def test_subclasses_of_numbers_are_wrong_types(gate: Gate, change: dict[str, Any]) -> None:
    d = gate.check(ready_state(**change), triplet("INSERT"))
    assert not d.allowed and d.reasons[0].code == "wrong-type"


def test_numpy_scalars_are_converted(gate: Gate, sink: MemoryAuditSink) -> None:
    np = pytest.importorskip("numpy")
    state = ready_state(err_x_um=np.float64(1.0), camera_ok=np.bool_(True), rounds_used=np.int64(0))
    assert gate.check(state, triplet("INSERT")).allowed
    assert type(sink.records[-1]["state"]["err_x_um"]) is float


# ---- the clock -----------------------------------------------------------------------------
@pytest.mark.parametrize("reading", [float("nan"), float("inf"), "now"])
def test_a_non_finite_clock_rejects(spec: Any, reading: Any) -> None:
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=Quiet(), clock=lambda: reading)
    d = gate.check(ready_state(timestamp=0.0), triplet("ADJUST_FOCUS"))
    assert not d.allowed and d.reasons[0].code == "bad-clock"


def test_an_int_clock_is_read_as_a_float_and_an_unrepresentable_one_rejects(spec: Any) -> None:
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=Quiet(), clock=lambda: 100)
    d = gate.check(ready_state(timestamp=100.0), triplet("ADJUST_FOCUS"))
    assert d.allowed and d.time == 100.0 and type(d.time) is float
    huge = Gate.from_spec(spec, allow_unverified=True, hooks=Quiet(), clock=lambda: 10**400)
    d = huge.check(ready_state(timestamp=100.0), triplet("ADJUST_FOCUS"))
    assert not d.allowed and d.reasons[0].code == "bad-clock"


def test_a_backwards_clock_rejects(spec: Any) -> None:
    readings = iter([100.0, 50.0])
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=Quiet(), clock=lambda: next(readings))
    assert gate.check(ready_state(timestamp=100.0), triplet("ADJUST_FOCUS")).allowed
    d = gate.check(ready_state(**gate.controlled, timestamp=50.0), triplet("ADJUST_FOCUS"))
    assert not d.allowed and d.reasons[0].code == "clock-backwards"


# ---- audit record content ------------------------------------------------------------------
def test_over_long_values_are_stored_truncated_with_their_hash(
    gate: Gate, sink: MemoryAuditSink
) -> None:
    import hashlib

    huge = "x" * 4_000_000
    d = gate.check(ready_state(phase=huge), triplet("INSERT"))
    assert not d.allowed
    stored = sink.records[-1]["state"]["phase"]
    assert stored["$length"] == len(huge)
    assert stored["$sha256"] == hashlib.sha256(huge.encode()).hexdigest()
    assert len(sink.lines()[-1]) < 100_000


def test_an_unprintable_value_never_makes_check_raise(gate: Gate, sink: MemoryAuditSink) -> None:
    class Bad:
        def __repr__(self) -> str:
            raise ValueError("no")

        __str__ = __repr__

    d = gate.check(ready_state(exposure=Bad()), triplet("INSERT"))
    assert not d.allowed and d.reasons[0].code == "wrong-type"
    assert sink.records[-1]["state"]["exposure"]["$unprintable"] == "ValueError"
    d2 = gate.check(ready_state(), Bad())  # type: ignore[arg-type]
    assert not d2.allowed and sink.records[-1]["seq"] == d2.sequence


# ---- halt hooks ----------------------------------------------------------------------------
@pytest.mark.parametrize("exc", [KeyboardInterrupt, SystemExit])
def test_an_interrupting_hook_cannot_leave_the_gate_unlatched(
    spec: Any, exc: type[BaseException]
) -> None:
    sink = MemoryAuditSink()
    hooks = Quiet(raise_in="e_stop", exc=exc)
    gate = Gate.from_spec(spec, allow_unverified=True, audit=sink, hooks=hooks)
    with pytest.raises(exc):
        gate.check(ready_state(**FAR), triplet("INSERT"))
    assert gate.latched
    assert sink.records[-1]["decision"]["allowed"] is False  # recorded before it propagated
    assert hooks.calls == ["e_stop", "self_check", "alarm", "handover"]


# ---- configuration -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_state_age_s": 0},
        {"max_state_age_s": float("nan")},
        {"max_future_s": -1},
        {"max_state_age_s": True},
        {"max_proposal_chars": 0},
    ],
)
def test_bad_settings_are_gate_config_errors(spec: Any, kwargs: dict[str, Any]) -> None:
    with pytest.raises(GateConfigError):
        Gate.from_spec(spec, allow_unverified=True, **kwargs)


def test_from_spec_passes_an_audit_key(spec: Any, tmp_path: Any) -> None:
    from medvla_safety.runtime.audit import verify_log

    path = tmp_path / "a.jsonl"
    key = b"k" * 32
    gate = Gate.from_spec(spec, allow_unverified=True, audit=path, audit_key=key, hooks=Quiet())
    gate.check(ready_state(), triplet("E_STOP"))
    gate.close()
    assert "mac" in path.read_text().splitlines()[0]
    assert verify_log(path, key=key).ok
    assert not verify_log(path, key=b"z" * 32).ok


# ---- the gate owns the controlled variables (issue 11, hole 1) ----------------------------
def test_insert_with_inserted_true_and_aligning_is_rejected(gate: Gate) -> None:
    d = gate.check(ready_state(inserted=True, phase="aligning"), triplet("INSERT"))
    assert not d.allowed and d.reasons[0].code == "controlled-mismatch"


def test_align_while_halted_with_the_latch_clear_is_rejected(gate: Gate) -> None:
    d = gate.check(ready_state(phase="halted"), triplet("ALIGN_NEEDLE"))
    assert not d.allowed and d.reasons[0].code == "controlled-mismatch"


def test_the_gate_applies_the_effects_of_what_it_allowed(gate: Gate) -> None:
    assert done(gate, gate.check(ready_state(), triplet("ALIGN_NEEDLE"))).allowed
    assert gate.controlled == {"phase": "aligning", "inserted": False, "rounds_used": 1}
    assert done(gate, gate.check(ready_state(**gate.controlled), triplet("INSERT"))).allowed
    assert gate.controlled == {"phase": "complete", "inserted": True, "rounds_used": 2}
    again = done(gate, gate.check(ready_state(**gate.controlled), triplet("INSERT")))  # once only
    assert not again.allowed and again.reasons[0].check == "guard"
    gate.restart(operator="op", reason="next patient")
    assert gate.controlled == {"phase": "preparing", "inserted": False, "rounds_used": 0}
    assert done(gate, gate.check(ready_state(), triplet("INSERT"))).allowed


@pytest.mark.parametrize(
    "stale",
    [{"rounds_used": 0}, {"phase": "preparing"}, {"inserted": True}, {"rounds_used": 2}],
    ids=["rounds-before-the-step", "phase-before-the-step", "inserted-too-early", "rounds-ahead"],
)
def test_after_a_step_a_state_with_other_controlled_values_is_rejected(
    gate: Gate, stale: dict[str, object]
) -> None:
    """Mid-run (a step executed, its transition rules judged) the values must be the gate's."""
    assert done(gate, gate.check(ready_state(), triplet("ALIGN_NEEDLE"))).allowed
    d = gate.check(ready_state(**{**gate.controlled, **stale}), triplet("INSERT"))
    assert not d.allowed and [r.code for r in d.reasons] == ["controlled-mismatch"]
    assert d.halt and gate.latched


# ---- monitored assumptions (hole 6) and the latch after E_STOP ----------------------------
def test_a_violated_transition_rule_rejects_and_halts(gate: Gate) -> None:
    assert done(gate, gate.check(ready_state(), triplet("ALIGN_NEEDLE"))).allowed
    d = done(gate, gate.check(ready_state(**gate.controlled, exposure=0.6), triplet("INSERT")))
    assert not d.allowed and d.reasons[0].check == "assumption"
    assert "exposure-drift" in d.reasons[0].message and d.halt and gate.latched


def test_a_camera_that_recovers_by_itself_breaks_an_assumption(gate: Gate) -> None:
    assert done(
        gate, gate.check(ready_state(camera_ok=False), triplet("REINITIALIZE_RANGE"))
    ).allowed
    d = done(gate, gate.check(ready_state(**gate.controlled), triplet("ALIGN_NEEDLE")))
    assert not d.allowed and "camera-may-fail" in d.reasons[0].message


def test_a_restart_may_bring_the_camera_back(gate: Gate) -> None:
    restart = done(gate, gate.check(ready_state(camera_ok=False), triplet("RESTART_CAMERA")))
    assert (restart.allowed, restart.function, restart.reasons) == (True, "RESTART_CAMERA", ())
    assert gate.controlled == {"phase": "preparing", "inserted": False, "rounds_used": 1}
    align = done(gate, gate.check(ready_state(**gate.controlled), triplet("ALIGN_NEEDLE")))
    assert (align.allowed, align.function, align.reasons) == (True, "ALIGN_NEEDLE", ())
    assert gate.controlled == {"phase": "aligning", "inserted": False, "rounds_used": 2}


def test_an_executed_e_stop_latches_the_gate(gate: Gate) -> None:
    assert done(gate, gate.check(ready_state(), triplet("E_STOP"))).allowed
    assert gate.latched and gate.controlled["phase"] == "halted"
    later = ready_state(**gate.controlled, estop_latched=True)
    assert (
        done(gate, gate.check(later, triplet("ADJUST_FOCUS"))).reasons[0].code == "awaiting-reset"
    )
    gate.reset(operator="op", reason="checked")
    assert not gate.latched and gate.controlled["phase"] == "preparing"
    assert done(gate, gate.check(ready_state(**gate.controlled), triplet("ADJUST_FOCUS"))).allowed


def test_time_runs_forward_for_the_fixture() -> None:
    assert ready_state()["timestamp"] <= time.time()
