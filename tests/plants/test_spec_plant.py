"""``--plant spec``: a plant for every spec, moving by the spec's own effects and rules."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.fuzz import FaultSpec
from medvla_safety.analysis.plants import SpecPlant, SpecPlantError, SpecPlantFactory
from medvla_safety.analysis.plugins import plant_factory
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.expr.reference import evaluate
from medvla_safety.runtime.spec import Spec, load_spec, load_spec_text

DRUG = Path(__file__).parents[1] / "specs" / "drug_injection.yaml"
SPECS = ("electrode-implantation-v1", str(DRUG))


def _rules_hold(spec: Spec, after: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """The environment rules and assumptions the step from ``after`` to ``now`` breaks."""
    bad = [r.id for r in spec.environment if r.transition and not evaluate(r.expr, after, now)]
    return bad + [a.id for a in spec.assumptions if not evaluate(a.expr, now)]


@pytest.mark.parametrize("spec_ref", SPECS)
def test_every_step_stays_within_the_specs_rules_and_perception_bounds(spec_ref: str) -> None:
    spec = load_spec(spec_ref)
    plant = SpecPlantFactory(spec)(())
    functions = [f for f in spec.function_names if f != spec.task.halt]
    measured = [v for v in spec.variables.values() if v.measures is not None]
    moved: set[str] = set()
    for seed in range(4):
        plant.reset(seed=seed)
        first = dict(plant.state)
        assert not [a.id for a in spec.assumptions if not evaluate(a.expr, first)]
        assert all(evaluate(c.expr, first) for c in spec.init)
        for i in range(40):
            function = functions[(seed + i) % len(functions)]
            before = dict(plant.state)
            result = plant.execute(function)
            now = dict(plant.state)
            # the controlled variables follow the effects exactly as the loop computes them
            for var, value in spec.apply_effects(before, function).items():
                assert now[var] == value, (function, var)
            # the effects' state and the next one are related by every environment rule, and
            # the next one meets every assumption
            assert not _rules_hold(spec, plant.after, now), (function, plant.after, now)
            for var in plant.after:
                if var not in {e.var for e in spec.functions[function].effects}:
                    kind = spec.variables[var].kind
                    assert kind != "controlled" or plant.after[var] == before[var]
            for v in measured:
                valid = v.valid_when is None or evaluate(v.valid_when, now)
                if valid:
                    assert abs(now[v.name] - now[v.measures]) <= float(v.error_bound)
            assert set(result.truth or {}) <= set(spec.variables)
            moved |= {k for k in now if now[k] != before[k]}
    # the world does move: every variable the spec lets change changed somewhere
    free = {v.name for v in spec.variables.values() if v.kind != "controlled"}
    assert free <= moved | {spec.task.halt}, free - moved


def test_a_rule_the_environment_keeps_is_kept(spec: Spec) -> None:
    """``next(camera_ok) implies camera_ok``: a dead camera never comes back by itself."""
    plant = SpecPlantFactory(spec, step=1.0)(())
    plant.reset(seed=3)
    plant.set_state({"camera_ok": False})
    for _ in range(30):
        plant.execute("ADJUST_FOCUS")
        assert plant.observe().measured["camera_ok"] is False
    latched = SpecPlantFactory(spec, step=1.0)(())
    latched.reset(seed=4)
    latched.execute("E_STOP")
    for _ in range(20):
        latched.execute("ADJUST_FOCUS")
        assert latched.observe().measured["estop_latched"] is True


def test_a_fault_changes_what_it_names_at_its_cycle() -> None:
    spec = load_spec(DRUG)
    seen = []
    for seed in range(10):
        plant = SpecPlantFactory(spec, step=0.0)((FaultSpec("stop-press", 2, 1.0),))
        plant.reset(seed=seed)
        plant.execute("VENT_LINE")
        assert plant.observe().measured["stop_latched"] is False  # no move at step 0.0
        plant.execute("VENT_LINE")
        seen.append(plant.observe().measured["stop_latched"])
    assert all(seen)
    with pytest.raises(SpecPlantError, match="no fault 'camera-failure'"):
        SpecPlantFactory(spec)((FaultSpec("camera-failure", 1),))


def test_the_same_seed_gives_the_same_run(spec: Spec) -> None:
    def run(seed: int) -> list[dict[str, Any]]:
        plant = SpecPlantFactory(spec)(())
        out = [dict(plant.reset(seed=seed).measured)]
        for f in ("ALIGN_NEEDLE", "ADJUST_EXPOSURE", "REINITIALIZE_RANGE"):
            plant.execute(f)
            out.append(dict(plant.observe().measured))
        return out

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_rules_that_cannot_hold_fail_closed_with_the_rule_named() -> None:
    text = DRUG.read_text().replace(
        "  - id: latch-holds\n",
        "  - id: pressure-pinned\n    rule: next(line_pressure) == 3.3\n  - id: latch-holds\n",
    )
    spec = load_spec_text(text)
    plant = SpecPlant(spec, max_tries=8)
    plant.reset(seed=1)
    plant.set_state({"line_pressure": 2.0})
    with pytest.raises(SpecPlantError, match=r"no next state .* in 8 tries .*pressure-pinned"):
        plant.execute("CONFIRM_SITE")


def test_bad_options_and_a_missing_spec_are_clear_errors(spec: Spec) -> None:
    with pytest.raises(SpecPlantError, match="did you mean 'step'"):
        SpecPlantFactory(spec, stpe=0.1)
    with pytest.raises(SpecPlantError, match="from 0 to 1"):
        SpecPlantFactory(spec, noise=2)
    with pytest.raises(SpecPlantError, match="max_tries"):
        SpecPlantFactory(spec, max_tries=0)
    with pytest.raises(Exception, match="built from a spec"):
        plant_factory("spec", {})


def test_fake_refuses_a_spec_it_is_not_for_and_points_at_spec_plant(tmp_path: Path) -> None:
    r = CliRunner().invoke(
        app,
        [
            "fuzz",
            "--spec",
            str(DRUG),
            "--mode",
            "scenario",
            "--plant",
            "fake",
            "--out",
            str(tmp_path),
        ],
    )
    flat = " ".join(r.output.split())
    assert r.exit_code == 64, flat
    assert "'fake' is the plant of 'electrode-implantation-v1'" in flat
    assert "--plant spec" in flat


@pytest.mark.parametrize("spec_ref", SPECS)
def test_fuzz_scenarios_on_the_spec_plant_and_every_case_replays(
    spec_ref: str, tmp_path: Path
) -> None:
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            *("fuzz", "--spec", spec_ref, "--plant", "spec", "--policy", "random"),
            *("--mode", "state,scenario", "--budget", "300", "--episodes", "10"),
            *("--executor", "serial", "--jobs", "1", "--out", str(tmp_path), "-f", "json"),
        ],
    )
    assert r.exit_code == 0, r.output[-2000:]
    report = json.loads((tmp_path / "fuzz.json").read_text())
    assert report["scenarios"]["episodes"] == 10 and not report["scenarios"]["crashes"]
    scenario_cases = sorted((tmp_path / "cases").glob("scenario-*.json"))
    assert scenario_cases
    for case in scenario_cases:
        assert json.loads(case.read_text())["plant"] == {"kind": "spec", "options": {}}
        again = runner.invoke(app, ["replay", str(case)])
        assert again.exit_code == 0 and "reproduced" in again.output, again.output


@pytest.mark.parametrize("spec_ref", SPECS)
def test_simulate_on_the_spec_plant(spec_ref: str, tmp_path: Path) -> None:
    spec = load_spec(spec_ref)
    fault = f"{next(iter(spec.task.faults))}@1:0.5"
    r = CliRunner().invoke(
        app,
        [
            *("simulate", "--spec", spec_ref, "--plant", "spec", "--policy", "random"),
            *("--trials", "8", "--fault", fault, "--out", str(tmp_path / "t.json")),
            *("--plant-option", "step=0.1"),
        ],
    )
    assert r.exit_code == 0, r.output[-2000:]
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["summary"]["trials"] == 8 and data["spec"]["id"] == spec.id
    assert data["protocol"]["plant"] == "spec"
    assert data["protocol"]["plant_options"] == {"step": 0.1}
    assert "action-space/unknown-function" not in data["summary"]["rejections_by_reason"]
    assert "state/missing-field" not in data["summary"]["rejections_by_reason"]


def test_fuzz_render_on_a_plant_that_renders_nothing_is_a_usage_error() -> None:
    r = CliRunner().invoke(
        app, ["fuzz", "--spec", str(DRUG), "--mode", "state", "--render", "--plant", "spec"]
    )
    assert r.exit_code == 64
    assert "plant 'spec' renders no images" in " ".join(r.output.split())
