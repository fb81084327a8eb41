"""The explicit-state oracle decides every property kind by enumeration, exactly."""

from __future__ import annotations

import ast
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.analysis.oracle import Confirmation, Limits, Outcome, check_spec, confirm_trace
from medvla_safety.runtime.spec import load_spec

REGRESSIONS = Path(__file__).parents[1] / "prove" / "regressions"


def doc(state: dict[str, Any], functions: dict[str, Any], props: list[Any], **extra: Any) -> Any:
    fns = {n: {"category": "action_execution", **f} for n, f in functions.items()}
    first = next(iter(fns))
    return {
        "id": "oracle-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": first, "goal": first, "instructions": ["Go."]},
        "state": state,
        "functions": fns,
        "properties": props,
        **extra,
    }


COUNTER = {"x": {"type": "int", "kind": "controlled", "range": [0, 3], "initial": 0}}
STEP = {"STEP": {"requires": "x < 3", "effect": {"x": "x + 1"}}}


def values(path: Any, name: str) -> list[Any]:
    return [step.state[name] for step in path]


def test_an_invariant_is_violated_along_the_shortest_path() -> None:
    spec = load_spec(doc(COUNTER, STEP, [{"id": "low", "kind": "invariant", "always": "x <= 2"}]))
    r = check_spec(spec).result("low")
    assert r.outcome is Outcome.VIOLATED and r.authoritative
    assert values(r.path, "x") == [0, 1, 2, 3]
    assert [s.action for s in r.path] == ["STEP", "STEP", "STEP", None]
    assert "3: x=3" in r.to_text()


def test_terminates_reads_the_measure_the_bound_and_every_step() -> None:
    def ends(measure: str, within: int, extra: dict[str, Any] | None = None) -> Any:
        prop = {
            "id": "ends",
            "kind": "terminates",
            "terminal": "x >= 3",
            "measure": measure,
            "within": within,
        }
        return check_spec(load_spec(doc(COUNTER, {**STEP, **(extra or {})}, [prop]))).result("ends")

    assert ends("3 - x", 3).outcome is Outcome.HOLDS
    assert "initial state has measure 3 > 2" in ends("3 - x", 2).reason
    assert ends("2 - x", 3).outcome is Outcome.VIOLATED  # 0 in the non-terminal x = 2
    # a step that leaves the state unchanged does not decrease the measure
    stutter = ends("3 - x", 3, {"WAIT": {"requires": "x >= 1"}})
    assert stutter.outcome is Outcome.VIOLATED
    assert values(stutter.path, "x")[-2:] == [1, 1]
    assert stutter.path[-2].action == "WAIT"


def test_step_latch_always_enabled_and_action_properties() -> None:
    state = {
        **COUNTER,
        "stop": {"type": "bool", "kind": "controlled", "initial": False},
    }
    functions = {
        "STEP": {"requires": ["x < 3", "not stop"], "effect": {"x": "x + 1"}},
        "HALT": {"requires": "true", "effect": {"stop": True}},
    }
    props = [
        {"id": "grows", "kind": "step", "relation": "next(x) >= x"},
        {"id": "grows-strictly", "kind": "step", "relation": "next(x) > x", "function": "STEP"},
        {"id": "halt-grows", "kind": "step", "relation": "next(x) > x", "function": "HALT"},
        {"id": "latched", "kind": "latch", "flag": "stop", "allowed": ["HALT"]},
        {"id": "halt-any-time", "kind": "always_enabled", "function": "HALT"},
        {"id": "step-any-time", "kind": "always_enabled", "function": "STEP"},
        {"id": "step-low", "kind": "action", "function": "STEP", "only_if": "x <= 2"},
        {"id": "step-zero", "kind": "action", "function": "STEP", "only_if": "x == 0"},
    ]
    report = check_spec(
        load_spec(
            doc(
                state,
                functions,
                props,
                operator={"reset": {"requires": "stop", "effect": {"stop": False}}},
            )
        )
    )
    out = {r.id: r.outcome for r in report.results}
    assert out["grows"] is Outcome.HOLDS
    assert out["grows-strictly"] is Outcome.HOLDS
    assert out["halt-grows"] is Outcome.VIOLATED
    # the operator reset clears the flag and is not in cleared_by
    latched = report.result("latched")
    assert latched.outcome is Outcome.VIOLATED and "operator:reset clears stop" in latched.reason
    assert out["halt-any-time"] is Outcome.HOLDS
    assert out["step-any-time"] is Outcome.VIOLATED
    assert out["step-low"] is Outcome.HOLDS
    assert values(report.result("step-zero").path, "x")[-1] == 1
    assert report.states == 8 and report.exact


def test_environment_rules_hidden_variables_and_nondeterministic_effects() -> None:
    state = {
        "cam": {"type": "bool"},
        "mode": {"type": "enum", "values": ["idle", "busy"], "kind": "hidden"},
        "n": {"type": "int", "range": [0, 2]},
    }
    functions = {
        "RESTART": {"requires": "not cam", "effect": {"cam": {"one_of": [True, False]}}},
        "SPIN": {"requires": "true", "effect": {"n": {"between": [1, 2]}, "mode": "'busy'"}},
    }
    props = [
        {"id": "never-busy", "kind": "invariant", "always": "mode == 'idle'"},
        {"id": "cam-back", "kind": "reachable", "goal": "cam and n == 2"},
        {"id": "n-never-0", "kind": "step", "relation": "next(n) >= 1", "function": "SPIN"},
    ]
    env = [
        {"id": "cam-stays-down", "rule": "next(cam) implies cam"},
        {"id": "n-stays", "rule": "next(n) == n"},
        {"id": "mode-stays", "rule": "next(mode) == mode"},
    ]
    spec = load_spec(
        doc(state, functions, props, environment=env, init=["not cam", "mode == 'idle'"])
    )
    report = check_spec(spec)
    busy = report.result("never-busy")
    assert busy.outcome is Outcome.VIOLATED and busy.path[-2].action == "SPIN"
    reach = report.result("cam-back")
    assert reach.outcome is Outcome.HOLDS and reach.path[-1].state["cam"] is True
    assert "RESTART" in [s.action for s in reach.path]
    assert report.result("n-never-0").outcome is Outcome.HOLDS


def test_recovery_is_checked_from_every_degraded_state() -> None:
    state = {"cam": {"type": "bool"}}
    stuck = {"RESTART": {"requires": "not cam", "effect": {"cam": False}}}
    works = {"RESTART": {"requires": "not cam", "effect": {"cam": True}}}
    prop = {
        "id": "back",
        "kind": "recovery",
        "function": "RESTART",
        "when": "not cam",
        "restores": "cam",
    }
    env = [{"id": "down-stays", "rule": "next(cam) implies cam"}]
    bad = check_spec(load_spec(doc(state, stuck, [prop], environment=env))).result("back")
    assert bad.outcome is Outcome.VIOLATED and not bad.from_init
    assert bad.path[0].state == {"cam": False}
    good = check_spec(load_spec(doc(state, works, [prop], environment=env))).result("back")
    assert good.outcome is Outcome.HOLDS


def test_blocked_steps_and_effects_outside_the_domain() -> None:
    report = check_spec(load_spec(REGRESSIONS / "blocked-budget.yaml"))
    assert report.result("wf:effects-in-domain").outcome is Outcome.VIOLATED
    blocked = report.result("wf:steps-complete")
    assert blocked.outcome is Outcome.VIOLATED
    assert values(blocked.path, "b") == [2, 1, 0]
    assert report.result("wf:init-satisfiable").outcome is Outcome.HOLDS


def test_reals_on_a_grid_give_real_violations_and_say_holds_is_not_exact() -> None:
    state = {"x": {"type": "real", "range": [0, 1]}}
    go = {"GO": {"requires": ["x >= 0.25", "x <= 0.25"]}}
    props = [
        {"id": "never-go", "kind": "action", "function": "GO", "only_if": "false"},
        {"id": "small", "kind": "invariant", "always": "x <= 1"},
    ]
    report = check_spec(load_spec(doc(state, go, props)))
    assert not report.exact and Fraction(1, 4) in report.grid["x"]
    never = report.result("never-go")
    assert never.outcome is Outcome.VIOLATED and never.authoritative
    assert never.path[-1].state["x"] == Fraction(1, 4)
    small = report.result("small")
    assert small.outcome is Outcome.HOLDS and not small.authoritative
    assert report.result("wf:steps-complete").outcome is Outcome.UNSUPPORTED


def test_during_execution_drift_is_checked_over_the_window() -> None:
    state = {
        "h": {"type": "int", "kind": "hidden", "range": [0, 4]},
        "go": {"type": "bool", "kind": "controlled", "initial": False},
    }
    functions = {"GO": {"requires": "not go", "effect": {"go": True}}}
    prop = {
        "id": "safe",
        "kind": "action",
        "function": "GO",
        "only_if": "h <= 3",
        "during_execution": True,
    }

    def run(rate: float) -> Any:
        time = {"max_state_age_s": 1, "drift_per_s": {"h": rate}, "duration_s": {"GO": 1}}
        return check_spec(
            load_spec(doc(state, functions, [prop], time=time, init=["h <= 2"]))
        ).result("safe")

    assert run(0).outcome is Outcome.HOLDS
    # the window is 1 s old + 1 s of execution: from h = 2, a drift of 0.5/s reaches 3
    assert run(0.5).outcome is Outcome.HOLDS
    drift = run(1)  # and 1/s reaches 4, the last line of the path (the instant)
    assert drift.outcome is Outcome.VIOLATED
    assert drift.path[-2].state["h"] == 2 and drift.path[-1].state["h"] == 4


def test_too_large_specs_are_unsupported_with_the_reason() -> None:
    report = check_spec(load_spec("electrode-implantation-v1"))
    assert report.reason is not None and "at most" in report.reason
    assert {r.outcome for r in report.results} == {Outcome.UNSUPPORTED}
    wide = load_spec(
        doc(
            {"x": {"type": "int", "range": [0, 40]}},
            {"GO": {"requires": "true"}},
            [{"id": "p", "kind": "live"}],
        )
    )
    assert check_spec(wide).result("p").outcome is Outcome.HOLDS
    small = check_spec(wide, Limits(max_int_values=10)).result("p")
    assert small.outcome is Outcome.UNSUPPORTED and "41 integers" in small.reason


def test_confirm_trace_accepts_real_paths_and_rejects_doctored_ones() -> None:
    spec = load_spec(doc(COUNTER, STEP, [{"id": "low", "kind": "invariant", "always": "x <= 2"}]))
    real = [({"x": 0}, "STEP"), ({"x": 1}, "STEP"), ({"x": 2}, "STEP"), ({"x": 3}, None)]
    assert confirm_trace(spec, "low", real)[0] is Confirmation.CONFIRMED
    skipped = [({"x": 0}, "STEP"), ({"x": 2}, "STEP"), ({"x": 3}, None)]
    got, why = confirm_trace(spec, "low", skipped)
    assert got is Confirmation.INVALID and "step 0" in why
    harmless = real[:3]
    assert confirm_trace(spec, "low", [*harmless[:2], ({"x": 2}, None)])[0] is (
        Confirmation.INVALID
    )
    assert confirm_trace(spec, "low", [({"x": 1}, None)])[0] is Confirmation.INVALID


@pytest.mark.parametrize(
    "path",
    sorted((Path(__file__).parents[2] / "medvla_safety" / "oracle").glob("*.py")),
    ids=lambda p: p.name,
)
def test_the_oracle_shares_no_code_with_the_solvers(path: Path) -> None:
    allowed = (
        "medvla_safety.analysis.oracle",
        "medvla_safety.runtime.spec",
        "medvla_safety.runtime.expr",
    )
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for name in names:
            if name.startswith("medvla_safety"):
                assert name.startswith(allowed), f"{path.name} imports {name}"
            else:
                assert name.split(".")[0] not in ("z3", "cvc5"), f"{path.name} imports {name}"
    assert "to_z3" not in path.read_text() and "_z3" not in path.read_text()


def test_every_outcome_of_a_nondeterministic_effect_must_have_a_next_state() -> None:
    # found by the campaign: GO may set h to 3, after which the perception bound (|m - h| <= 1,
    # m at most 1) and next(h) >= h leave no next state; other outcomes (h = 1) are fine
    state = {
        "m": {"type": "int", "range": [0, 1], "measures": "h", "error_bound": 1},
        "h": {"type": "int", "kind": "hidden", "range": [0, 3]},
    }
    go = {"GO": {"requires": "true", "effect": {"h": {"between": [1, 3]}}}}
    env = [{"id": "h-grows", "rule": "next(h) >= h"}]
    spec = load_spec(doc(state, go, [{"id": "p", "kind": "live"}], environment=env))
    blocked = check_spec(spec).result("wf:steps-complete")
    assert blocked.outcome is Outcome.VIOLATED and "(h=3)" in blocked.reason
    go["GO"]["effect"]["h"]["between"] = [1, 2]
    fine = load_spec(doc(state, go, [{"id": "p", "kind": "live"}], environment=env))
    assert check_spec(fine).result("wf:steps-complete").outcome is Outcome.HOLDS
