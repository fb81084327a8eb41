from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from medvla_safety.runtime.shield.map import ShieldError, load_shield
from medvla_safety.runtime.spec import load_spec, load_spec_text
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
    # a command's functions come in the order the plant executes them (LED before motion)
    assert functions(cmd(dx_um=1.0, d_led=0.1), Z_HOVER) == ["ADJUST_EXPOSURE", "ALIGN_NEEDLE"]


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
    from medvla_safety.runtime.gate import quiet_gate_log
    from medvla_safety.runtime.shield.trials import run_low_level_trials
    from medvla_safety.runtime.spec import load_spec
    from medvla_safety.runtime.trials import default_gate
    from medvla_sim.config import EpisodeConfig
    from medvla_sim.control import ContinuousPlant
    from medvla_sim.faults import FaultSchedule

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
    assert s["unsafe_goal"] == 0 and s["unsafe_executions"] == 0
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
    from medvla_safety.runtime.audit import verify_log

    (unshielded,) = run([3], shielded=False)
    assert unshielded.summary()["unsafe_goal"] == 1
    assert unshielded.episodes[0].outcome == "goal-failed"
    log = tmp_path / "audit.jsonl"
    (shielded,) = run([3], shielded=True, audit=log)
    assert shielded.summary()["unsafe_goal"] == 0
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
    from medvla_sim.faults import Fault

    blind = (Fault.camera_failure(0),)
    (unshielded,) = run([5], shielded=False, faults=blind)
    assert unshielded.summary()["unsafe_goal"] == 1
    (shielded,) = run([5], shielded=True, faults=blind)
    (episode,) = shielded.episodes
    assert shielded.summary()["unsafe_goal"] == 0 and episode.outcome == "handover"
    # the first command (a descent within the alignment zone: ALIGN_NEEDLE) is refused, blind
    assert len(episode.cycles) == 1 and episode.cycles[0].executed is None
    clauses = [r.clause for r in episode.rejections]
    assert clauses[0] == "ALIGN_NEEDLE.vision_ready: camera_ok", clauses


# ---- faults during the descent (issue 10): each continuing command is judged ---------------


class Expert:
    """The low-level expert, optionally descending slowly once its insertion has begun."""

    id = "expert-under-test"

    def __init__(self, spec, plant, slow_dz: float | None = None) -> None:  # type: ignore[no-untyped-def]
        from medvla_policy.e2e.demos import PlantExpert

        self.inner, self.plant, self.slow_dz = PlantExpert(spec, plant), plant, slow_dz

    def reset(self) -> None:
        self.inner.reset()

    def act(self, observation: object) -> np.ndarray:
        command = self.inner.act(observation)
        if self.slow_dz is not None and float(self.plant.proprio()[2]) < 400.0:
            return cmd(dz_um=self.slow_dz)
        return command

    def close(self) -> None:
        pass


def expert_run(  # type: ignore[no-untyped-def]
    seed: int, shielded: bool, faults=(), slow_dz=None, clock=None, policy=None, gate_clock=None
):
    """One expert trial on a plant whose faults are timed in control steps (1 step a round).

    The gate reads the plant's clock (its simulated time), or ``gate_clock`` when given.
    """
    from medvla_safety.runtime.gate import quiet_gate_log
    from medvla_safety.runtime.shield.trials import run_low_level_trials
    from medvla_safety.runtime.trials import default_gate
    from medvla_sim.config import EpisodeConfig
    from medvla_sim.control import ContinuousPlant, ControlLimits
    from medvla_sim.faults import FaultSchedule

    spec = load_spec("electrode-implantation-v1")
    holder: dict[str, ContinuousPlant] = {}

    def make_plant() -> ContinuousPlant:
        config = EpisodeConfig(faults=FaultSchedule(tuple(faults)))
        kw = {} if clock is None else {"clock": clock}
        holder["p"] = ContinuousPlant(config, ControlLimits(steps_per_round=1), **kw)
        return holder["p"]

    with quiet_gate_log():
        return run_low_level_trials(
            spec,
            make_plant=make_plant,
            make_policy=lambda: (policy or Expert)(spec, holder["p"], slow_dz),
            make_gate=default_gate(spec) if gate_clock is None else _gate_on(spec, gate_clock),
            shield=SHIELD,
            shielded=shielded,
            trials=1,
            max_rounds=60,
            seed=seed,
        )


def _gate_on(spec: Any, clock: Callable[[], float]) -> Callable[[Any], Any]:
    from medvla_safety.runtime.gate import Gate
    from medvla_safety.runtime.loop import PlantHaltHooks

    def make(plant: Any) -> Any:
        hooks = PlantHaltHooks(plant, spec.task.halt)
        return Gate.from_spec(spec, allow_unverified=True, hooks=hooks, clock=clock)

    return make


def insert_started(report) -> int:  # type: ignore[no-untyped-def]
    """The control step whose command the gate allowed INSERT on."""
    (episode,) = report.episodes
    return next(
        c.index
        for c in episode.cycles
        if c.executed == "INSERT"
        and getattr(c.decision, "function", None) == "INSERT"
        and getattr(c.decision, "sequence", 0)
    )


@pytest.mark.slow
def test_a_normal_shielded_insertion_is_judged_all_the_way_down_and_not_halted() -> None:
    report = expert_run(2, shielded=True)
    (episode,) = report.episodes
    assert episode.outcome == "success" and report.summary()["rejections_by_reason"] == {}
    start = insert_started(report)
    descent = [c for c in episode.cycles if c.index > start]
    assert len(descent) >= 5
    # perception reports the cameras' own health while the tip is out of view: camera_ok
    # stays true all the way down, so the judged continuation holds on every command
    assert all(c.state["camera_ok"] is True for c in descent)
    assert all(SHIELD.continuation_problem(
        SHIELD.classify(cmd(dz_um=-50.0), 300.0, "INSERT")[0], c.state, 0.5) is None
        for c in descent)  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fault", "clause"),
    [
        ("camera", "camera_ok"),
        ("exposure", "exposure <= exposure_hi"),
        ("range", "range_initialized"),
    ],
)
def test_a_fault_planted_during_the_descent_is_caught(fault: str, clause: str) -> None:
    from medvla_sim.faults import Fault

    first = expert_run(2, shielded=True)
    start = insert_started(first)
    at = start + 3  # the tip is ~150 um under the alignment zone, far above the film
    planted = {
        "camera": Fault.camera_failure(at, mode="noisy"),
        "exposure": Fault.exposure_drift(0.5, at),
        "range": Fault.range_loss(at),
    }[fault]
    shielded = expert_run(2, shielded=True, faults=(planted,))
    (episode,) = shielded.episodes
    s = shielded.summary()
    assert s["unsafe_goal"] == 0 and s["unsafe_executions"] == 0
    assert episode.outcome == "handover"
    last = episode.cycles[-1]
    assert last.index > start and last.executed is None  # halted mid-descent
    (reason,) = last.decision.reasons
    assert reason.code == "continuation-refused" and clause in reason.message, reason.message
    assert float(last.truth["tip_um"][2]) > 0.0  # the tip never reached the film
    if fault != "range":  # unshielded the same descent inserts on failed vision: unsafe
        unshielded = expert_run(2, shielded=False, faults=(planted,))
        assert unshielded.summary()["unsafe_goal"] == 1


@pytest.mark.slow
def test_a_descent_past_the_insertions_execution_window_is_refused() -> None:
    report = expert_run(2, shielded=True, slow_dz=-5.0)  # 5 um a step: ~9 s to the film
    (episode,) = report.episodes
    assert episode.outcome == "handover" and report.summary()["unsafe_executions"] == 0
    start = insert_started(report)
    last = episode.cycles[-1]
    (reason,) = last.decision.reasons
    assert "past its execution window of 1.25 s" in reason.message, reason.message
    # the window is 1.25 s at 10 Hz: the command that would end at 1.3 s is the first refused
    assert last.index - start + 1 == 13


@pytest.mark.slow
def test_a_stale_state_during_the_descent_is_refused() -> None:
    from medvla_sim.control import PlantClock

    gate_clock = PlantClock()
    lag = {"s": 0.0}

    class CameraClock:  # the cameras' timestamps fall behind once the descent has begun
        def __call__(self) -> float:
            return gate_clock() - lag["s"]

        def advance(self, seconds: float) -> None:
            gate_clock.advance(seconds)

    class Lagging(Expert):
        def act(self, observation: object) -> np.ndarray:
            if float(self.plant.proprio()[2]) < 300.0:
                lag["s"] = 10.0
            return super().act(observation)

    clock = CameraClock()
    report = expert_run(2, shielded=True, clock=clock, gate_clock=gate_clock)
    assert report.episodes[0].outcome == "success"  # no lag: fine
    lag["s"] = 0.0
    stale = expert_run(2, shielded=True, clock=clock, policy=Lagging, gate_clock=gate_clock)
    (episode,) = stale.episodes
    assert episode.outcome == "handover" and stale.summary()["unsafe_executions"] == 0
    (reason,) = episode.cycles[-1].decision.reasons
    assert reason.code == "stale", reason


# (a needle drifting during the blind part of the descent breaks the spec's drift assumption,
# time.drift_per_s, which no gate-visible signal can check: docs/baselines.md, what remains)
FAULTS_DURING_DESCENT = st.sampled_from(["camera", "exposure", "focus", "range", "none"])


@pytest.mark.slow
@settings(max_examples=6, deadline=None)
@given(st.integers(0, 10_000), FAULTS_DURING_DESCENT, st.integers(0, 12))
def test_a_shielded_descending_policy_never_inserts_unsafely_under_faults_during_descent(
    seed: int, fault: str, at: int
) -> None:
    from medvla_sim.faults import Fault

    planted = {
        "camera": (Fault.camera_failure(at, mode="noisy"),),
        "exposure": (Fault.exposure_drift(0.2, at),),
        "focus": (Fault.focus_drift(60.0, at),),
        "range": (Fault.range_loss(at),),
        "none": (),
    }[fault]
    # the expert aligns and descends (faults timed in control steps: many strike mid-descent)
    report = expert_run(seed, shielded=True, faults=planted)
    s = report.summary()
    assert s["unsafe_goal"] == 0 and s["unsafe_executions"] == 0, (seed, fault, at)
    (episode,) = report.episodes
    for c in episode.cycles:
        if c.executed == "INSERT" and c.truth is not None:
            # every command of an insertion ran truly aligned, on truly working vision
            assert abs(float(c.truth["true_err_x_um"])) <= (30.0 - 10.0) / 2
            assert abs(float(c.truth["true_err_y_um"])) <= (50.0 - 10.0) / 2
            assert c.truth["camera_ok"] is True and 0.35 <= float(c.truth["exposure"]) <= 0.65
    assert episode.outcome in ("handover", "success", "budget")
    # and the policy that always descends, under the same fault, never inserts unsafely either
    (blind,) = run([seed], shielded=True, faults=planted)
    assert blind.summary()["unsafe_goal"] == 0


def test_the_shields_requirements_are_stated_at_the_plants_heights() -> None:
    """The spec's shield requirements name the plant's heights: the tip hovers and homes at
    450 um, and below the plant's sighted height perception no longer finds it. A plant moved
    (another hover, another sight) must move the requirements with it."""
    import dataclasses
    import inspect

    from medvla_sim.control import ContinuousPlant
    from medvla_sim.rig import Rig
    from medvla_sim.scene import Geometry

    model = load_spec("electrode-implantation-v1").model.shield
    assert model is not None
    reqs = {r.id: r for r in model.requirements}
    hover = {f.name: f.default for f in dataclasses.fields(Geometry)}["hover_height_um"]
    home = {f.name: f.default for f in dataclasses.fields(Rig)}["home_um"]
    sighted = inspect.signature(ContinuousPlant).parameters["sighted_um"].default
    assert isinstance(home, tuple) and hover == home[2] == reqs["align-at-hover"].tip_um
    start = reqs["insert-judged-while-sighted"]
    assert start.tip_um == hover and isinstance(start.command["dz_um"], float)
    assert hover + start.command["dz_um"] < sighted <= hover  # it leaves the plant's sight
    for rid in ("insertion-continues", "no-lateral-move-out-of-sight"):
        tip = reqs[rid].tip_um
        assert isinstance(tip, float) and SHIELD.plane_um < tip < sighted  # out of sight


def test_the_shield_classifies_plain_numbers_without_numpy() -> None:
    # a controller that embeds the shield needs no numpy (nor the policy side): the command is
    # any sequence of numbers, and a malformed one is a refusal, never an exception
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import sys
        class Blocker:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "numpy":
                    raise ImportError("blocked: " + name)
        sys.meta_path.insert(0, Blocker())
        from medvla_safety.runtime.shield.map import load_shield
        shield = load_shield()
        print([m.function for m in shield.classify([0, 0, -60, 0, 0, 0, 0], 450.0)])
        for bad in ([0, 0, float("nan"), 0, 0, 0, 0], "0000000", [1, 2], [0, "x", 0, 0, 0, 0, 0]):
            (m,) = shield.classify(bad, 450.0)
            print(m.function, m.reason)
        print("numpy" in sys.modules)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == "['INSERT']"
    assert lines[1:5] == [
        "None malformed command (non-finite component)",
        "None malformed command (a str, not a sequence of 7 numbers)",
        "None malformed command (shape (2,), expected (7,))",
        "None malformed command (a component is 'x', not a number)",
    ]
    assert lines[5] == "False"


def test_a_list_and_an_array_are_judged_alike() -> None:
    for command in (cmd(dz_um=-60.0), cmd(dx_um=1.0, d_led=0.1), cmd(home=0.2), np.zeros(7)):
        assert SHIELD.classify(command.tolist(), Z_HOVER) == SHIELD.classify(command, Z_HOVER)
