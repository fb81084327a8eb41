"""INSERT is proved for its whole execution, not only the decision instant."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.prove.encoding import MEASURED_AFTER
from medvla_safety.errors import SpecError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec, canonical_json, load_spec, load_spec_text
from tests.conftest import SPEC_PATH

PID = "insert-only-when-truly-aligned"
DRIFT_X = "    true_err_x_um: 0.1\n"


def shipped_with(*changes: tuple[str, str]) -> str:
    text = SPEC_PATH.read_text()
    for old, new in changes:
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


def insert_result(spec: Spec) -> Any:
    return prove(spec, only={PID}).result(PID)


def test_the_shipped_insert_property_is_proved_over_the_execution(spec: Spec) -> None:
    assert spec.timing is not None
    # 0.1 um/s x (3 s age + 0.1 s skew + 1.25 s INSERT) = 0.435 um <= the 0.5 um margin
    assert spec.timing.window_s("INSERT") * spec.timing.drift_per_s["true_err_x_um"] <= 0.5
    r = insert_result(spec)
    assert r.verdict is Verdict.PROVED, r.message
    assert "whole execution" in r.message
    for part in (
        "time:max-state-age",
        "assume:time:clock-skew",
        "assume:time:duration:INSERT",
        "assume:time:drift:true_err_x_um",
        "assume:time:drift:true_err_y_um",
    ):
        assert part in r.core, r.core
    # what the proof takes on trust about the world: the gate enforces the age, not the rest
    assert "assume:time:drift:true_err_x_um" in r.assumptions
    assert "time:max-state-age" not in r.assumptions


def test_the_execution_proof_rests_on_the_state_measured_after_the_last_action(
    spec: Spec,
) -> None:
    # the window starts at a measurement taken after the previous function finished (the
    # gate enforces it: tests/gate/test_measured_after.py), so only drift moves the truth
    r = insert_result(spec)
    assert MEASURED_AFTER in r.core, r.core
    assert MEASURED_AFTER not in r.assumptions  # enforced by the gate, not taken on trust


def test_drift_times_the_window_beyond_the_margin_is_refuted() -> None:
    # 0.2 um/s x 4.35 s = 0.87 um > 0.5 um: the decision-instant proof (the old one) holds,
    # the proof over the execution does not
    text = shipped_with((DRIFT_X, "    true_err_x_um: 0.2\n"))
    # (without its shield: a shield's continuation of INSERT needs the execution proof)
    bare = text[: text.index("\nshield:")] + text[text.index("\ninit:") :]
    instant = load_spec_text(bare.replace("    during_execution: true\n", "", 1), "s.yaml")
    assert insert_result(instant).verdict is Verdict.PROVED
    r = insert_result(load_spec_text(text, "s.yaml"))
    assert r.verdict is Verdict.REFUTED, r.message
    assert "only through drift during the execution" in r.message
    assert r.trace is not None and r.trace.from_init
    last = r.trace.steps[-1]
    assert last.action == "INSERT"
    # at the decision the true error is inside the clearance; drift takes it out
    assert abs(last.state["true_err_x_um"]) <= 10
    text_out = "\n".join(r.trace.explanation)
    assert "during its execution: up to 4.35 s after the state's measurement" in text_out
    assert "true_err_x_um may drift by up to 0.2 per s x 4.35 s = 0.87" in text_out
    assert "fails: abs(true_err_x_um) <=" in text_out


def test_the_window_is_exact_at_the_margin() -> None:
    # rate x 4.35 s == 0.5 um exactly proves; one part in 10^20 more skew refutes
    at_margin = shipped_with((DRIFT_X, "    true_err_x_um: 10 / 87\n"))
    assert insert_result(load_spec_text(at_margin, "s.yaml")).verdict is Verdict.PROVED
    over = at_margin.replace(
        "max_clock_skew_s: 0.1 ", "max_clock_skew_s: 0.10000000000000000001 ", 1
    )
    assert over != at_margin
    assert insert_result(load_spec_text(over, "s.yaml")).verdict is Verdict.REFUTED


def test_a_guard_that_fails_at_the_decision_shows_that_plainer_counterexample(
    mutate: Any,
) -> None:
    broken = mutate(
        lambda d: d["functions"]["INSERT"].update(
            requires=["active", "vision_ready", "range_initialized"]
        )
    )
    r = insert_result(broken)
    assert r.verdict is Verdict.REFUTED
    assert "fails already at the decision instant" in r.message
    assert r.trace is not None
    truth = r.trace.steps[-1].state
    assert abs(truth["true_err_x_um"]) > 10 or abs(truth["true_err_y_um"]) > 20


def test_the_cli_prints_the_drift_counterexample(tmp_path: Path) -> None:
    p = tmp_path / "s.yaml"
    p.write_text(shipped_with((DRIFT_X, "    true_err_x_um: 0.2\n")))
    result = CliRunner().invoke(app, ["prove", str(p)])
    assert result.exit_code == 1, result.output
    assert "may drift by up to 0.2 per s" in result.output


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            (("time:\n  max_state_age_s: 3.0", "timing:\n  max_state_age_s: 3.0"),),
            "unknown key 'timing' (did you mean 'time'?)",
        ),
        (
            (("  duration_s:\n    INSERT: 1.25", "  duration_s:\n    ALIGN_NEEDLE: 1.25"),),
            "which has no duration",
        ),
        ((("    true_err_y_um: 0.1\n", ""),), "reads hidden variable 'true_err_y_um'"),
        ((("    true_err_y_um: 0.1\n", "    err_y_um: 0.1\n"),), "must be a hidden number"),
        ((("max_state_age_s: 3.0", "max_state_age_s: 0"),), "max_state_age_s must be positive"),
        ((("max_clock_skew_s: 0.1", "max_clock_skew_s: -0.1"),), "must be at least 0"),
        ((("    INSERT: 1.25", "    INSERTT: 1.25"),), "did you mean 'INSERT'"),
        ((("max_state_age_s: 3.0", "max_state_age_s: .inf"),), "not a finite number"),
    ],
)
def test_time_section_errors_are_located(changes: Any, message: str) -> None:
    with pytest.raises(SpecError) as info:
        load_spec_text(shipped_with(*changes), "s.yaml")
    text = str(info.value)
    assert message in text, text


def test_during_execution_without_a_time_section_is_a_spec_error(spec_doc: Any) -> None:
    del spec_doc["time"]
    with pytest.raises(SpecError, match="has no time: section"):
        load_spec(spec_doc)


def test_a_spec_without_a_time_section_keeps_its_identity(spec_doc: Any) -> None:
    # the new keys are optional: a document without them hashes as before they existed
    del spec_doc["time"]
    del spec_doc["shield"]  # its continuation of INSERT needs the time section
    for p in spec_doc["properties"]:
        p.pop("during_execution", None)
    spec = load_spec(spec_doc)
    assert spec.timing is None
    assert '"time"' not in canonical_json(spec.model)
