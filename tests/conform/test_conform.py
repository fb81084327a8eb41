"""conform: an honest gate run is a path of the proved system; doctored logs are not.

Each doctored log is re-chained (every hash recomputed), so ``audit verify`` passes it and only
``conform`` finds where the run left the spec.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.conform import conform
from medvla_safety.errors import ConformError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.audit import JsonlAuditLog, canonical, seal, verify_log
from medvla_safety.runtime.audit.log import GENESIS
from medvla_safety.runtime.audit.records import RECORD_VERSION, continuation_record
from medvla_safety.runtime.gate import Gate
from medvla_safety.runtime.spec import Spec
from tests.conftest import ready_state, triplet

pytestmark = pytest.mark.conform_skip("these logs are checked, and doctored, by the tests")


def _state(gate: Gate, ts: float, **changes: Any) -> dict[str, Any]:
    return ready_state(**{**gate.controlled, "timestamp": ts, **changes})


def honest_run(spec: Spec, path: Path) -> list[dict[str, Any]]:
    """A real gate run: the records it wrote, with a continuation of INSERT (line 8)."""
    now = [1000.0]
    gate = Gate.from_spec(
        spec, allow_unverified=True, audit=JsonlAuditLog(path), clock=lambda: now[0]
    )

    def at(t: float, ts: float, fn: str, **changes: Any) -> bool:
        now[0] = t
        return gate.check(_state(gate, ts, **changes), triplet(fn)).allowed

    assert at(1000.0, 999.9, "REINITIALIZE_RANGE")  # line 1
    assert at(1001.0, 1000.5, "ALIGN_NEEDLE")  # line 2
    assert not at(1002.0, 1001.5, "INSERT", err_x_um=20.0)  # line 3: guard, halt, latch
    assert at(1003.0, 1002.5, "E_STOP", estop_latched=True)  # line 4
    now[0] = 1004.0
    gate.reset(operator="ana", reason="checked")  # line 5
    assert at(1005.0, 1004.5, "ADJUST_FOCUS")  # line 6
    assert at(1006.0, 1005.5, "INSERT", focus=0.81)  # line 7
    assert at(1008.0, 1007.5, "E_STOP")  # line 8 (the continuation is inserted before it)
    now[0] = 1009.0
    gate.restart(operator="loop", reason="next patient")
    gate.close()
    records = [json.loads(line) for line in path.read_text().splitlines()]
    state = _state(gate, 1006.4, focus=0.81)
    state.update(phase="complete", inserted=True, rounds_used=5)
    cont = continuation_record(
        seq=0, time=1006.5, spec=spec.ref, function="INSERT", started=7, state=state, ends=1006.6
    )
    records.insert(7, cont)
    return rechain(records, path)


def rechain(records: list[dict[str, Any]], path: Path) -> list[dict[str, Any]]:
    """Number and chain ``records`` again (a forger's re-hash) and write them to ``path``."""
    prev, out, renumbered = GENESIS, [], {}
    seq = 0
    for rec in records:
        body = {k: v for k, v in rec.items() if k not in ("hash", "prev", "mac")}
        if "seq" in body or body.get("kind") != "completion":  # a completion has no number
            seq += 1
        if "seq" in body:
            renumbered[body["seq"]] = seq
            body["seq"] = seq
        if "started" in body:  # a continuation names the decision it continues
            body["started"] = renumbered.get(body["started"], body["started"])
        if body.get("kind") == "unrecorded":
            body["from"] = seq
        sealed = seal(body, prev)
        prev = sealed["hash"]
        out.append(sealed)
    path.write_text("".join(canonical(r) + "\n" for r in out))
    assert verify_log(path).ok
    return out


@pytest.fixture
def log(spec: Spec, tmp_path: Path) -> tuple[Path, list[dict[str, Any]]]:
    path = tmp_path / "audit.jsonl"
    return path, honest_run(spec, path)


def doctor(log: tuple[Path, list[dict[str, Any]]], line: int, **fields: Any) -> Path:
    path, records = log
    records = [dict(r) for r in records]
    for key, value in fields.items():
        target = records[line - 1]
        *parents, leaf = key.split("__")
        for p in parents:
            target[p] = dict(target[p])
            target = target[p]
        if value is DROP:
            del target[leaf]
        else:
            target[leaf] = value
    rechain(records, path)
    return path


DROP = object()


def test_an_honest_gate_run_conforms(spec: Spec, log: tuple[Path, list[dict[str, Any]]]) -> None:
    path, records = log
    result = conform(path, spec)
    assert result.ok, result.divergence
    assert (result.records, result.decisions, result.allowed) == (len(records), 7, 6)
    assert (result.resets, result.continuations) == (2, 1)
    assert result.unchecked == ()
    # schema 2: the gate's reset names the operator action it applied; a restart applies none
    assert (records[4]["v"], records[4]["action"], records[-1]["action"]) == (
        RECORD_VERSION,
        "operator:reset",
        None,
    )


def expect(path: Path, spec: Spec, line: int, rule: str, *words: str) -> None:
    result = conform(path, spec)
    assert not result.ok
    d = result.divergence
    assert d is not None
    assert (d.line, d.rule) == (line, rule), d
    for w in words:
        assert w in str(d), d


def test_a_state_measured_before_the_last_allowed_function_finished(spec: Spec, log: Any) -> None:
    # item 3: REINITIALIZE_RANGE allowed at t = 1000, ALIGN_NEEDLE judged on a state of 999.95
    path = doctor(log, 2, state__timestamp=999.95)
    expect(path, spec, 2, "time", "REINITIALIZE_RANGE", "finished", "999.95")


def test_a_state_measured_during_insert_after_insert(spec: Spec, log: Any) -> None:
    # INSERT takes time.duration_s = 1.25 s: a state measured 1 s after its decision is not after it
    path = doctor(log, 9, decision__function="ADJUST_FOCUS", state__timestamp=1007.0)
    expect(path, spec, 9, "time", "INSERT", "1.25", "1007.25")


def test_a_continuation_beyond_the_proved_window(spec: Spec, log: Any) -> None:
    # item 4: the last admitted descent 4.99 s after the INSERT decision, where 1.25 s is proved
    path = doctor(log, 8, time=1007.9, ends=1010.99, state__timestamp=1007.8)
    expect(path, spec, 8, "continuation", "time.duration_s.INSERT", "4.99")


def test_a_continuation_of_nothing_in_progress(spec: Spec, log: Any) -> None:
    path = doctor(log, 8, started=6)
    expect(path, spec, 8, "continuation", "INSERT allowed at seq 7")


def test_a_function_judged_on_a_stale_measurement(spec: Spec, log: Any) -> None:
    path = doctor(log, 7, state__timestamp=1002.5)  # 3.5 s old; the proof covers 3 s
    expect(path, spec, 7, "time", "max_state_age_s", "3.5")


def test_a_reset_that_did_not_apply_the_declared_action(spec: Spec, log: Any) -> None:
    # item 5: the reset applied no operator action; the gate's phase stayed halted
    path = doctor(log, 5, action=None, controlled__phase="halted")
    expect(path, spec, 5, "reset", "operator:reset", "None")


def test_a_reset_whose_controlled_values_are_not_the_action_s(spec: Spec, log: Any) -> None:
    path = doctor(log, 5, controlled__phase="halted")
    expect(path, spec, 5, "reset", "phase = 'preparing'", "'halted'")


def test_a_state_after_an_old_reset_that_breaks_the_latch(spec: Spec, log: Any) -> None:
    # a v1 reset names neither its action nor its values: the next state shows the phase kept
    # 'halted' with the E-stop latch clear, and the gate allowed a function in it
    path = doctor(log, 5, v=1, action=DROP, controlled=DROP)
    doctor((path, [json.loads(x) for x in path.read_text().splitlines()]), 6, state__phase="halted")
    result = conform(path, spec)
    d = result.divergence
    assert d is not None and (d.line, d.rule) == (6, "effect"), d
    assert "phase = 'preparing'" in d.expected and "'halted'" in d.found
    assert any("v1 log" in note for note in result.unchecked)


def test_a_function_allowed_while_latched(spec: Spec, log: Any) -> None:
    path = doctor(log, 4, decision__function="ADJUST_FOCUS")
    expect(path, spec, 4, "latch", "only E_STOP")


def test_a_rejection_without_the_halt_protocol(spec: Spec, log: Any) -> None:
    path = doctor(log, 3, decision__halt=[])
    expect(path, spec, 3, "halt", "no halt steps")


def test_a_guard_that_did_not_hold(spec: Spec, log: Any) -> None:
    path = doctor(log, 7, state__err_x_um=9.0)  # outside the 7.5 um window, INSERT allowed
    expect(path, spec, 7, "guard", "INSERT", "abs(err_x_um) <= align_window_x_um", "9.0")


def test_an_effect_not_applied(spec: Spec, log: Any) -> None:
    path = doctor(log, 7, state__rounds_used=4)  # ADJUST_FOCUS counted no round
    expect(path, spec, 7, "effect", "rounds_used = 5", "rounds_used = 4")


def test_an_environment_rule_broken_between_decisions(spec: Spec, log: Any) -> None:
    path = doctor(log, 7, state__exposure=0.6)  # exposure jumped 0.1 > exposure_drift_max
    expect(path, spec, 7, "environment", "env:exposure-drift")


def test_gate_times_that_go_backwards(spec: Spec, log: Any) -> None:
    path = doctor(log, 7, time=1004.9)
    expect(path, spec, 7, "time", "never decrease")


# ---- the command line ---------------------------------------------------------------------


def test_the_command_exits_0_1_or_64(spec: Spec, log: Any, tmp_path: Path) -> None:
    path, _ = log
    runner = CliRunner()
    r = runner.invoke(app, ["conform", str(path), "--spec", str(spec.file)])
    assert r.exit_code == 0, r.output
    assert "CONFORMS" in r.output
    r = runner.invoke(app, ["conform", str(path)])  # the spec the log names, by its id
    assert r.exit_code == 0, r.output
    doctor(log, 7, state__err_x_um=9.0)
    r = runner.invoke(app, ["conform", str(path), "--spec", str(spec.file), "-f", "json"])
    assert r.exit_code == 1, r.output
    body = json.loads(r.output)
    assert body["divergence"]["line"] == 7 and body["divergence"]["rule"] == "guard"
    r = runner.invoke(app, ["conform", str(path), "--spec", str(spec.file)])
    assert r.exit_code == 1 and "DIVERGES" in r.output and "line 7" in r.output
    # a log that does not verify, one that cannot be read, and another spec's: exit 64
    text = path.read_text().replace('"err_x_um":9.0', '"err_x_um":1.0', 1)
    path.write_text(text)
    r = runner.invoke(app, ["conform", str(path), "--spec", str(spec.file)])
    assert r.exit_code == 64, r.output
    r = runner.invoke(app, ["conform", str(tmp_path / "missing.jsonl"), "--spec", str(spec.file)])
    assert r.exit_code == 64, r.output
    other = Path(__file__).resolve().parents[1] / "specs"
    mine = tmp_path / "fresh.jsonl"
    honest_run(spec, mine)
    r = runner.invoke(app, ["conform", str(mine), "--spec", str(sorted(other.glob("*.yaml"))[0])])
    assert r.exit_code == 64, r.output
    with pytest.raises(ConformError, match="not verify"):
        conform(path, spec)


def clear_stop_spec(spec_doc: dict[str, Any]) -> Spec:
    """The shipped spec with its latch cleared by an operator action named clear_stop."""
    from medvla_safety.runtime.spec import load_spec
    from medvla_safety.runtime.spec.model import TaskModel

    spec_doc["operator"] = {"clear_stop": spec_doc["operator"]["reset"]}
    if "reset" in TaskModel.model_fields:  # a spec that declares the action its reset applies
        spec_doc["task"]["reset"] = "clear_stop"
    for p in spec_doc["properties"]:
        if p["kind"] == "latch":
            p["cleared_by"] = ["clear_stop"]
    return load_spec(spec_doc)


def test_the_declared_reset_action_is_the_one_that_clears_the_latch(
    spec: Spec, spec_doc: dict[str, Any]
) -> None:
    from medvla_safety.analysis.conform import declared_reset

    assert getattr(declared_reset(spec), "label", None) == "operator:reset"
    assert getattr(declared_reset(clear_stop_spec(spec_doc)), "label", None) == (
        "operator:clear_stop"
    )


def test_a_reset_that_ignores_an_action_not_named_reset(
    spec_doc: dict[str, Any], tmp_path: Path
) -> None:
    # item 5: the latch is cleared by clear_stop; a reset that applied nothing left the phase
    # 'halted' while the E-stop latch is clear, and the gate then allowed a function
    spec = clear_stop_spec(spec_doc)
    path = tmp_path / "audit.jsonl"
    now = [1000.0]
    gate = Gate.from_spec(spec, allow_unverified=True, audit=path, clock=lambda: now[0])
    assert gate.check(_state(gate, 999.9), triplet("E_STOP")).allowed
    now[0] = 1001.0
    gate.reset(operator="ana", reason="checked")
    gate.close()
    records = [json.loads(line) for line in path.read_text().splitlines()]
    records[1] = {**records[1], "action": None, "controlled": {**records[1]["controlled"]}}
    records[1]["controlled"]["phase"] = "halted"
    later = {**records[0], "time": 1002.0, "decision": {**records[0]["decision"]}}
    later["state"] = {**records[0]["state"], "timestamp": 1001.5, "phase": "halted"}
    later["state"]["rounds_used"] = 1
    later["decision"]["function"] = "ALIGN_NEEDLE"
    rechain([records[0], records[1], later], path)
    expect(path, spec, 2, "reset", "operator:clear_stop", "None")
    records[1].pop("action")
    records[1].pop("controlled")
    records[1]["v"] = 1
    rechain([records[0], records[1], later], path)
    expect(path, spec, 3, "effect", "phase = 'preparing'", "'halted'")


def test_records_lost_to_a_failed_write_latch_the_run_and_are_said_unchecked(
    spec: Spec, log: Any
) -> None:
    path, records = log
    lost = {"v": 2, "kind": "unrecorded", "seq": 0, "time": 1003.5, "error": "disk full"}
    rechain([*records[:4], lost, *records[4:]], path)  # lost after E_STOP, before the reset
    result = conform(path, spec)
    assert result.ok, result.divergence
    assert any("unrecorded" in note for note in result.unchecked)
    # a failed write rejects and latches: a function allowed after it, with no reset, diverges
    lost["time"] = 1005.5
    rechain([*records[:6], lost, *records[6:]], path)
    expect(path, spec, 8, "latch", "only E_STOP")


def test_a_new_gate_on_a_log_starts_a_new_run(spec: Spec, tmp_path: Path) -> None:
    path = tmp_path / "audit.jsonl"
    now = [1000.0]
    first = Gate.from_spec(spec, allow_unverified=True, audit=path, clock=lambda: now[0])
    assert first.check(_state(first, 999.9), triplet("E_STOP")).allowed  # latched
    first.close()
    now[0] = 1001.0
    second = Gate.from_spec(spec, allow_unverified=True, audit=path, clock=lambda: now[0])
    assert second.check(_state(second, 1000.9), triplet("REINITIALIZE_RANGE")).allowed
    second.close()
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert [r["opened"] for r in records] == [1, 2]
    assert conform(path, spec).ok
    for r in records:
        r.pop("opened")  # a log that does not show the second gate: its run looks latched
    rechain(records, path)
    expect(path, spec, 2, "latch", "only E_STOP")


def _aligning_takes_a_second(spec: Spec) -> Spec:
    from medvla_safety.runtime.spec import load_spec

    doc = spec.model.model_dump(mode="json")
    doc["time"]["duration_s"]["ALIGN_NEEDLE"] = 1.0
    return load_spec(doc)


def _completed_run(spec: Spec, path: Path) -> list[dict[str, Any]]:
    """ALIGN_NEEDLE (declared 1 s) reported finished 0.3 s after its decision."""
    now = [1000.0]
    gate = Gate.from_spec(
        spec, allow_unverified=True, audit=JsonlAuditLog(path), clock=lambda: now[0]
    )

    def at(t: float, ts: float, fn: str) -> bool:
        now[0] = t
        return gate.check(_state(gate, ts), triplet(fn)).allowed

    assert at(1000.0, 999.9, "REINITIALIZE_RANGE")  # line 1
    assert at(1001.0, 1000.5, "ALIGN_NEEDLE")  # line 2
    now[0] = 1001.35
    gate.completed("ALIGN_NEEDLE", at=1001.3)  # line 3: the plant's report
    assert at(1001.5, 1001.4, "INSERT")  # line 4: after the report, before 1002.0
    gate.close()
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_a_reported_completion_is_recorded_and_conform_follows_it(
    spec: Spec, tmp_path: Path
) -> None:
    spec = _aligning_takes_a_second(spec)
    path = tmp_path / "audit.jsonl"
    records = _completed_run(spec, path)
    assert records[2]["kind"] == "completion" and "seq" not in records[2]
    assert (records[2]["function"], records[2]["at"]) == ("ALIGN_NEEDLE", 1001.3)
    assert verify_log(path).ok
    result = conform(path, spec)
    assert result.ok, result.divergence
    # without the report the same states break the declared duration ...
    without = rechain([r for r in records if r.get("kind") != "completion"], path)
    assert len(without) == len(records) - 1
    expect(path, spec, 3, "time", "ALIGN_NEEDLE", "duration_s.ALIGN_NEEDLE")
    # ... a report later than the next state's measurement does too ...
    doctor((path, records), 3, at=1001.45)
    expect(path, spec, 4, "time", "the completion the plant reported")
    # ... and a report of a function that was not the last executed is no completion
    doctor((path, records), 3, function="REINITIALIZE_RANGE")
    expect(path, spec, 3, "completion", "executed last (ALIGN_NEEDLE)")
    doctor((path, records), 3, at=900.0)
    expect(path, spec, 3, "completion", "at or after ALIGN_NEEDLE's decision")


def test_a_completion_that_cannot_be_recorded_is_refused(spec: Spec) -> None:
    from medvla_safety.errors import AuditError

    class Broken:
        last_sequence = 0

        def __init__(self) -> None:
            self.fail = False

        def append(self, record: dict[str, Any]) -> None:
            if self.fail:
                raise OSError("disk full")

        def close(self) -> None:
            pass

    sink = Broken()
    now = [1000.0]
    gate = Gate.from_spec(spec, allow_unverified=True, audit=sink, clock=lambda: now[0])
    assert gate.check(_state(gate, 999.9), triplet("REINITIALIZE_RANGE")).allowed
    sink.fail = True
    with pytest.raises(AuditError, match="completion of REINITIALIZE_RANGE not recorded"):
        gate.completed("REINITIALIZE_RANGE", at=1000.05)
    # the gate's own rule stands: a state measured before decision + skew is refused
    sink.fail = False
    now[0] = 1000.2
    d = gate.check(_state(gate, 1000.06), triplet("ALIGN_NEEDLE"))
    assert [r.code for r in d.reasons] == ["before-last-action"]
