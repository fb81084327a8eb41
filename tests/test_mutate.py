"""Mutation analysis of specs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from medvla_safety.cli import app
from medvla_safety.executor import SerialExecutor
from medvla_safety.mutate import expression_mutations, mutants, run_mutation
from medvla_safety.spec import load_spec


def test_expression_mutations() -> None:
    ops = {(op, text) for op, _, text in expression_mutations("a and x < 3")}
    assert ("drop-conjunct", "x < 3") in ops
    assert ("drop-conjunct", "a") in ops
    assert ("flip-comparison", "a and x >= 3") in ops
    assert ("move-boundary", "a and x <= 3") in ops


def test_every_operator_is_generated(spec_doc: dict[str, Any]) -> None:
    ms = mutants(spec_doc)
    ops = {m.operator for m in ms}
    assert ops == {
        "drop-clause",
        "drop-conjunct",
        "flip-comparison",
        "move-boundary",
        "shift-constant",
        "drop-rule",
        "drop-effect",
        "clear-latch",
    }
    assert len({m.id for m in ms}) == len(ms)
    # mutants are real changes of valid documents
    changed = [m for m in ms if m.doc != spec_doc]
    assert len(changed) == len(ms)


def test_key_mutants_are_killed(spec_doc: dict[str, Any]) -> None:
    wanted = {
        "drop-clause:INSERT.requires[3]",  # INSERT without the alignment clause
        "shift-constant:perception_bound_umx1.5",  # margin below the perception bound
        "drop-rule:latch-holds",  # the latch may clear by itself
        "clear-latch:E_STOP.estop_latched",  # a function clears the latch
        "clear-latch:RESTART_CAMERA.estop_latched",
        "drop-effect:E_STOP.estop_latched",  # E_STOP does not latch
        "drop-conjunct:definitions.active#3",  # decisions beyond the budget
    }
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    status = {r.id: r.status for r in report.results}
    assert set(status) == wanted
    assert all(s == "killed" for s in status.values()), status
    killers = {r.id: r.killed_by for r in report.results}
    assert "insert-only-when-truly-aligned" in killers["drop-clause:INSERT.requires[3]"]
    assert "estop-latch" in killers["drop-rule:latch-holds"]
    assert "estop-latches" in killers["drop-effect:E_STOP.estop_latched"]
    assert "budget-respected" in killers["drop-conjunct:definitions.active#3"]


def test_harmless_mutants_survive_and_are_listed(spec_doc: dict[str, Any]) -> None:
    wanted = {"drop-rule:focus-drift", "shift-constant:perception_bound_umx0.5"}
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    assert {r.id for r in report.survivors} == wanted
    assert report.score == 0.0


def test_invalid_mutants_do_not_count(spec_doc: dict[str, Any]) -> None:
    report = run_mutation(
        spec_doc, executor=SerialExecutor(), only=lambda m: m.id == "shift-constant:exposure_hix0.5"
    )
    assert report.results[0].status == "invalid" and "must be below" in report.results[0].detail
    assert report.score == 1.0


def test_mutants_of_the_original_spec_load(spec: Any) -> None:
    doc = spec.model.model_dump(mode="json", exclude_none=True)
    assert load_spec(doc).sha256 == spec.sha256


def test_cli_mutate_json(tmp_path: Path) -> None:
    import yaml

    from tests.prove.test_prove import TWO_STEP

    p = tmp_path / "two.yaml"
    p.write_text(yaml.safe_dump(TWO_STEP))
    out = tmp_path / "m.json"
    r = CliRunner().invoke(
        app, ["mutate", str(p), "--executor", "serial", "--format", "json", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["counts"]["killed"] + data["counts"]["survived"] + data["counts"]["unknown"] > 0
    r = CliRunner().invoke(app, ["mutate", str(p), "--executor", "serial", "--min-score", "1.01"])
    assert r.exit_code == 1


def test_guard_direction(spec: Any, mutate: Any) -> None:
    from medvla_safety.mutate import guard_direction

    stricter = mutate(
        lambda d: d["definitions"]["vision_ready"].update(
            expr="camera_ok and exposure > exposure_lo and exposure <= exposure_hi "
            "and focus >= focus_min"
        )
    )
    looser = mutate(lambda d: d["functions"]["ADJUST_FOCUS"].update(requires=["active"]))
    assert guard_direction(spec, stricter) == "stricter"
    assert guard_direction(spec, looser) == "looser"
    assert guard_direction(spec, spec) == "same"


def test_survivors_are_explained(spec_doc: dict[str, Any]) -> None:
    wanted = {
        "move-boundary:definitions.vision_ready#1",
        "drop-rule:focus-drift",
        "drop-clause:ADJUST_FOCUS.requires[1]",
    }
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    notes = {r.id: r.detail for r in report.results}
    assert notes["move-boundary:definitions.vision_ready#1"].startswith("stricter")
    assert notes["drop-rule:focus-drift"].startswith("no property relies")
    assert notes["drop-clause:ADJUST_FOCUS.requires[1]"].startswith("LOOSER")
    assert report.restrictive == 1
    assert report.adjusted_score == 0.0
