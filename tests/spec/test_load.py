"""Loading specs: the shipped spec, located errors, load-time checks, the canonical hash."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.errors import SpecError
from medvla_safety.runtime.spec import SpecModel, builtin_specs, load_spec, load_spec_text
from tests.conftest import SPEC_PATH, ready_state

PAPER_FUNCTIONS = {
    "ADJUST_EXPOSURE": "image_regulation",
    "ADJUST_FOCUS": "image_regulation",
    "REINITIALIZE_RANGE": "state_management",
    "RESTART_CAMERA": "state_management",
    "E_STOP": "safety_control",
    "ALIGN_NEEDLE": "action_execution",
    "INSERT": "action_execution",
}


def test_shipped_spec_has_the_papers_seven_functions(spec: Any) -> None:
    assert spec.id == "electrode-implantation-v1"
    assert {n: a.category for n, a in spec.functions.items()} == PAPER_FUNCTIONS
    assert spec.functions["E_STOP"].clauses[0].text == "true"


def test_insert_guard_clauses(spec: Any) -> None:
    ids = [c.id for c in spec.functions["INSERT"].clauses]
    assert ids == ["active", "vision_ready", "range_initialized", "aligned"]
    ids = [c.id for c in spec.functions["ALIGN_NEEDLE"].clauses]
    assert ids == ["active", "vision_ready", "range_initialized"]


def test_hidden_variables_are_not_gate_variables(spec: Any) -> None:
    names = {v.name for v in spec.gate_variables}
    assert "true_err_x_um" not in names and "err_x_um" in names
    assert [a.id for a in spec.assumptions] == ["perception:err_x_um", "perception:err_y_um"]


def test_allowed_set(spec: Any) -> None:
    state = ready_state()
    state.pop("timestamp")
    assert spec.allowed(state) == set(PAPER_FUNCTIONS)
    assert spec.allowed({**state, "estop_latched": True}) == {"E_STOP"}
    assert "INSERT" not in spec.allowed({**state, "err_x_um": 7.6})
    assert "INSERT" in spec.allowed({**state, "err_x_um": -7.5})


def test_apply_effects(spec: Any) -> None:
    state = ready_state(rounds_used=2)
    assert spec.apply_effects(state, "INSERT") == {
        "inserted": True,
        "phase": "complete",
        "rounds_used": 3,
    }
    assert spec.apply_effects({**state, "rounds_used": 12}, "E_STOP")["rounds_used"] == 12
    assert spec.apply_effects(state, "operator:reset") == {"phase": "preparing"}


def test_registry_and_ids() -> None:
    assert builtin_specs()["electrode-implantation-v1"].resolve() == SPEC_PATH.resolve()
    assert load_spec("electrode-implantation-v1").sha256 == load_spec(SPEC_PATH).sha256
    with pytest.raises(SpecError, match="did you mean 'electrode-implantation-v1'"):
        load_spec("electrode-implantation-v2")


def test_canonical_hash_ignores_formatting_but_not_content(spec: Any) -> None:
    text = SPEC_PATH.read_text()
    reformatted = "# a comment\n" + text.replace("version: 1.0.0", "version:   '1.0.0'")
    assert load_spec_text(reformatted).sha256 == spec.sha256
    changed = text.replace("value: 7.5", "value: 7.4")
    assert load_spec_text(changed).sha256 != spec.sha256


def test_json_schema_is_valid_json() -> None:
    schema = SpecModel.model_json_schema()
    assert schema["title"] == "SpecModel"
    assert "functions" in schema["properties"]
    json.dumps(schema)


def located(text: str, needle: str) -> tuple[int, int]:
    """(line, column) of ``needle`` in ``text``, 1-based."""
    for i, line in enumerate(text.splitlines(), start=1):
        if needle in line:
            return i, line.index(needle) + 1
    raise AssertionError(needle)


def broken(text_change: tuple[str, str]) -> tuple[SpecError, str]:
    text = SPEC_PATH.read_text()
    old, new = text_change
    assert old in text
    changed = text.replace(old, new, 1)
    with pytest.raises(SpecError) as info:
        load_spec_text(changed, "broken.yaml")
    return info.value, changed


def test_unknown_name_is_located_with_a_suggestion() -> None:
    err, text = broken(
        (
            "requires: [active, vision_ready, range_initialized, aligned]",
            "requires: [active, vision_ready, range_initialised, aligned]",
        )
    )
    issue = err.first
    assert issue.file == "broken.yaml"
    assert (issue.line, issue.column) == located(text, "range_initialised")
    assert issue.hint == "did you mean 'range_initialized'?"
    assert "broken.yaml:" in str(err)


def test_error_inside_an_expression_points_at_the_token() -> None:
    err, text = broken(
        (
            "    rule: abs(next(exposure) - exposure) <= exposure_drift_max",
            "    rule: abs(next(exposure) - exposure) <= exposure_drift_mx",
        )
    )
    assert (err.first.line, err.first.column) == located(text, "exposure_drift_mx")
    assert err.first.hint == "did you mean 'exposure_drift_max'?"


def test_all_problems_are_reported_at_once() -> None:
    text = SPEC_PATH.read_text()
    text = text.replace("requires: [active, camera_ok]", "requires: [active, camra_ok]")
    with pytest.raises(SpecError) as info:
        load_spec_text(text)
    assert len(info.value.issues) == 2  # both ADJUST_* functions


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("exposure_hi: {value: 0.65", "exposure_hi: {value: 0.30"), "must be below"),
        (("exposure_lo: {value: 0.35", "exposure_lo: {value: .nan"), "finite"),
        (("max_rounds: {value: 12,", "max_rounds: {value: -1,"), "must be positive"),
        (("id: electrode-implantation-v1", "id: Electrode"), "does not match"),
        (("\nconstants:", "\nconstant:"), "did you mean 'constants'?"),
        (("    category: safety_control", "    category: safety"), "not allowed"),
        (
            ("      inserted: true\n", "      inserted: 3\n"),
            "is a number, but the variable is bool",
        ),
        (("      phase: \"'complete'\"", "      phase: \"'done'\""), "not a member"),
        (("  - not estop_latched\n", "  - not estop_latched and\n"), "ends too early"),
        (
            ("rule: next(camera_ok) implies camera_ok", "rule: next(phase) == phase"),
            "controlled variables change only by function effects",
        ),
        (("schema_version: 2", "schema_version: 1"), "reads spec schema 2, not 1"),
        (("  halt: E_STOP ", "  halt: E_STP "), "unknown function 'E_STP'"),
        (("  goal: INSERT ", "  goal: INSRT "), "did you mean 'INSERT'?"),
        (("    range-loss: [range_initialized]", "    range-loss: [range_init]"), "unknown"),
        (("    estop-press: [estop_latched]", "    estop-press: [inserted]"), "controlled"),
        (
            (
                "    range: [0.0, 1.0]\n    description: mean",
                "    range: [0.0, .inf]\n    description: mean",
            ),
            "finite",
        ),
    ],
)
def test_load_time_checks(change: tuple[str, str], message: str) -> None:
    err, _ = broken(change)
    assert message in str(err)


def test_a_spec_without_a_task_is_refused_with_a_hint(mutate: Any) -> None:
    with pytest.raises(SpecError, match="missing required key 'task'"):
        mutate(lambda d: d.pop("task"))
    with pytest.raises(SpecError, match="at least 1 item"):
        mutate(lambda d: d["task"].update(instructions=[]))


def test_the_task_names_the_variables_read_from_the_images(spec: Any, mutate: Any) -> None:
    assert spec.task.image_variables == ("exposure", "focus", "err_x_um", "err_y_um")
    assert all(spec.variables[n].kind == "observed" for n in spec.task.image_variables)
    # each mistake is a located spec error with a hint
    for names, message in (
        (["exposure", "focuss"], "image variable 'focuss' is not a state variable"),
        (["inserted"], "image variable 'inserted' is a controlled variable"),
        (["true_err_x_um"], "image variable 'true_err_x_um' is a hidden variable"),
        (["focus", "focus"], "image variable 'focus' is named twice"),
    ):
        with pytest.raises(SpecError, match=message) as err:
            mutate(lambda d, names=names: d["task"].update(image_variables=names))
        assert "task.image_variables" in str(err.value)
    # left out, the task reads none, and the spec hashes as it did before the key existed
    bare = mutate(lambda d: (d["task"].pop("image_variables"), d["task"].pop("expert")))
    assert bare.task.image_variables == ()
    empty = mutate(lambda d: (d["task"].update(image_variables=[]), d["task"].pop("expert")))
    assert empty.sha256 == bare.sha256
    # (the shipped spec's hash before task.image_variables and task.expert existed)
    assert bare.sha256 == "5218184b7f5c5cdb42d50d4101b253d75fc0aaecfa5fbaa609541f731cfeb5c8"


def test_the_task_names_its_expert_by_id_or_import_string(spec: Any, mutate: Any) -> None:
    assert spec.task.expert == "scripted-expert-v1"
    assert load_spec("vial-pick-place-v1").task.expert == "medvla_policy.vial_expert:VialExpert"
    for ref in ("my_pkg.experts:Expert", "random-v1"):
        assert mutate(lambda d, ref=ref: d["task"].update(expert=ref)).task.expert == ref
    # not a proposer reference: a located spec error, never passed on
    for bad in ("os.system('rm')", "pkg:mod:Class", "Scripted Expert", "", "x" * 201):
        with pytest.raises(SpecError) as err:
            mutate(lambda d, bad=bad: d["task"].update(expert=bad))
        assert "task.expert" in str(err.value)
    # left out: None, and the spec hashes as it did before the key existed
    bare = mutate(lambda d: d["task"].pop("expert"))
    assert bare.task.expert is None
    assert bare.sha256 != spec.sha256


def test_infinite_numbers_in_effects_are_refused(mutate: Any) -> None:
    with pytest.raises(SpecError, match="inf is not a finite number"):
        mutate(
            lambda d: d["functions"]["ADJUST_FOCUS"]["effect"].update(
                focus={"between": [0.0, float("inf")]}
            )
        )


def test_duplicate_keys_are_errors() -> None:
    err, _ = broken(("  H7:", "  H1: again\n  H7:"))
    assert "duplicate key 'H1'" in str(err)


def test_guards_may_not_read_ground_truth(mutate: Any) -> None:
    with pytest.raises(SpecError, match="hidden"):
        mutate(lambda d: d["functions"]["INSERT"].update(requires="abs(true_err_x_um) <= 1"))
    with pytest.raises(SpecError, match="next\\(\\) is only allowed in environment rules"):
        mutate(lambda d: d["functions"]["INSERT"].update(requires="next(camera_ok)"))
    with pytest.raises(SpecError, match="enabled\\(\\) is only allowed in properties"):
        mutate(lambda d: d["functions"]["INSERT"].update(requires="enabled(E_STOP)"))


def test_controlled_effects_must_be_deterministic(mutate: Any) -> None:
    with pytest.raises(SpecError, match="deterministic"):
        mutate(lambda d: d["functions"]["INSERT"]["effect"].update(rounds_used="any"))


def test_nonlinear_arithmetic_is_rejected(mutate: Any) -> None:
    with pytest.raises(SpecError, match="not linear"):
        mutate(lambda d: d["definitions"].update(bad="err_x_um * err_y_um > 1"))


def test_definition_cycles_are_reported(mutate: Any) -> None:
    def cycle(d: dict[str, Any]) -> None:
        d["definitions"]["a"] = "b"
        d["definitions"]["b"] = "a"

    with pytest.raises(SpecError, match="cycle"):
        mutate(cycle)


def test_unreadable_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match="not found"):
        load_spec(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("id: [unclosed\n")
    with pytest.raises(SpecError, match="YAML syntax error") as info:
        load_spec(bad)
    assert info.value.first.line is not None
    bad.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(SpecError, match="cannot read"):
        load_spec(bad)
    bad.write_text("- a list\n")
    with pytest.raises(SpecError, match="mapping"):
        load_spec(bad)
