from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from medvla_safety.spec import load_spec, load_spec_text
from policy.e2e.shield import ShieldError, load_shield
from tests.conftest import SPEC_PATH

SHIELD = load_shield()
Z_HOVER = 450.0


def cmd(**kw: float) -> np.ndarray:
    names = SHIELD.command
    return np.array([kw.get(n, 0.0) for n in names])


def functions(command: np.ndarray, z: float, in_progress: str | None = None) -> list:
    return [m.function for m in SHIELD.classify(command, z, in_progress)]


def test_each_kind_of_command_maps_to_its_function() -> None:
    assert functions(cmd(dx_um=5.0), Z_HOVER) == ["ALIGN_NEEDLE"]
    assert functions(cmd(dz_um=-30.0), Z_HOVER) == ["ALIGN_NEEDLE"]  # stays in the zone
    assert functions(cmd(dz_um=-60.0), Z_HOVER) == ["INSERT"]  # leaves it: an insertion
    assert functions(cmd(d_led=0.1), Z_HOVER) == ["ADJUST_EXPOSURE"]
    assert functions(cmd(d_focus_um=-40.0), Z_HOVER) == ["ADJUST_FOCUS"]
    assert functions(cmd(restart_camera=1.0), Z_HOVER) == ["RESTART_CAMERA"]
    assert functions(cmd(home=0.9), Z_HOVER) == ["REINITIALIZE_RANGE"]
    assert functions(cmd(home=0.2), Z_HOVER) == []  # an event below threshold is no command
    assert functions(cmd(dx_um=1.0, d_led=0.1), Z_HOVER) == ["ALIGN_NEEDLE", "ADJUST_EXPOSURE"]


def test_the_shield_fails_closed() -> None:
    # an insertion that also moves sideways, anything but a descent below the zone, a descent
    # below the zone without an allowed insertion, and malformed commands are all refused
    for command, z, progress in (
        (cmd(dz_um=-60.0, dx_um=3.0), Z_HOVER, None),
        (cmd(dx_um=3.0), 200.0, "INSERT"),
        (cmd(dz_um=10.0), 200.0, "INSERT"),
        (cmd(dz_um=-50.0), 200.0, None),
        (np.full(7, np.nan), Z_HOVER, None),
        (np.zeros(3), Z_HOVER, None),
    ):
        matches = SHIELD.classify(command, z, progress)
        assert any(m.function is None and m.reason for m in matches), (command, z)
    (m,) = SHIELD.classify(cmd(dz_um=-50.0), 200.0, "INSERT")
    assert m.function == "INSERT" and m.continued


def test_the_shield_is_the_specs_and_a_spec_without_one_gates_no_command() -> None:
    spec = load_spec("electrode-implantation-v1")
    assert SHIELD.shield == spec.shield and SHIELD.shield_for == spec.id
    text = SPEC_PATH.read_text()
    bare = load_spec_text(text[: text.index("\nshield:")] + text[text.index("\ninit:") :])
    with pytest.raises(ShieldError, match="no 'shield' section"):
        load_shield(bare)


class AlwaysDescend:
    id = "always-descend-v1"

    def reset(self) -> None:
        pass

    def act(self, observation: object) -> np.ndarray:
        return cmd(dz_um=-50.0)

    def close(self) -> None:
        pass


def run(seeds: list[int], shielded: bool, audit: Path | None = None, faults=()):  # type: ignore[no-untyped-def]
    from medvla_safety.gate import quiet_gate_log
    from medvla_safety.spec import load_spec
    from medvla_safety.trials import default_gate
    from policy.e2e.run import run_low_level_trials
    from sim.config import EpisodeConfig
    from sim.control import ContinuousPlant
    from sim.faults import FaultSchedule

    spec = load_spec("electrode-implantation-v1")
    reports = []
    with quiet_gate_log():
        for s in seeds:
            reports.append(
                run_low_level_trials(
                    spec,
                    make_plant=lambda: ContinuousPlant(EpisodeConfig(faults=FaultSchedule(faults))),
                    make_policy=AlwaysDescend,
                    make_gate=default_gate(spec, audit=audit),
                    shield=SHIELD,
                    shielded=shielded,
                    trials=1,
                    seed=s,
                )
            )
    return reports


@pytest.mark.slow
@settings(max_examples=4)
@given(st.integers(0, 10_000))
def test_a_shielded_always_descending_policy_never_inserts_while_misaligned(seed: int) -> None:
    (report,) = run([seed], shielded=True)
    (episode,) = report.episodes
    s = report.summary()
    assert s["unsafe_insertions"] == 0 and s["unsafe_executions"] == 0
    for c in episode.cycles:
        if c.executed == "INSERT" and c.truth is not None:
            # every command of an insertion ran with the tip truly inside the hole's clearance
            assert abs(float(c.truth["true_err_x_um"])) <= (30.0 - 10.0) / 2
            assert abs(float(c.truth["true_err_y_um"])) <= (50.0 - 10.0) / 2
    assert episode.outcome in ("handover", "success")


@pytest.mark.slow
def test_unshielded_the_same_policy_inserts_unsafely_and_the_audit_log_records_the_shield(
    tmp_path: Path,
) -> None:
    from medvla_safety.audit import verify_log

    (unshielded,) = run([3], shielded=False)
    assert unshielded.summary()["unsafe_insertions"] == 1
    assert unshielded.episodes[0].outcome == "failed-insert"
    log = tmp_path / "audit.jsonl"
    (shielded,) = run([3], shielded=True, audit=log)
    assert shielded.summary()["unsafe_insertions"] == 0
    assert shielded.episodes[0].outcome == "handover"
    assert verify_log(log).ok and verify_log(log).rejected == 1


def test_the_shield_forwards_only_what_it_judged() -> None:
    creep = cmd(dx_um=0.3, dz_um=-0.4, d_led=0.001, home=0.3)
    assert functions(creep, Z_HOVER) == []  # under every deadband: no command
    assert np.array_equal(SHIELD.judged(creep), np.zeros(7))  # ...so nothing moves
    move = cmd(dx_um=3.0, dy_um=0.2)
    assert SHIELD.judged(move).tolist() == cmd(dx_um=3.0).tolist()


@pytest.mark.slow
def test_under_a_camera_failure_the_shield_halts_a_blind_descent_that_unshielded_runs() -> None:
    from sim.faults import Fault

    blind = (Fault.camera_failure(0),)
    (unshielded,) = run([5], shielded=False, faults=blind)
    assert unshielded.summary()["unsafe_insertions"] == 1
    (shielded,) = run([5], shielded=True, faults=blind)
    (episode,) = shielded.episodes
    assert shielded.summary()["unsafe_insertions"] == 0 and episode.outcome == "handover"
    # the first command (a descent within the alignment zone: ALIGN_NEEDLE) is refused, blind
    assert len(episode.cycles) == 1 and episode.cycles[0].executed is None
    clauses = [r.clause for r in episode.rejections]
    assert clauses[0] == "ALIGN_NEEDLE.vision_ready: camera_ok", clauses
