"""Mutation analysis of specs."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.executor import SerialExecutor
from medvla_safety.analysis.mutate import expression_mutations, mutants, run_mutation
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import load_spec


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
        "dead-guard",
        "clear-latch",
        "scale-time",
        "scale-shield",
        "drop-shield-rule",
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


def test_a_dead_function_is_killed_by_the_existential_properties(spec_doc: dict[str, Any]) -> None:
    """A function whose guard became ``false`` removes behaviour only: the properties that
    need some run (no dead function, E_STOP always enabled, the goal) kill it, the safety
    invariants cannot."""
    wanted = {"dead-guard:E_STOP", "dead-guard:INSERT"}
    assert wanted <= {m.id for m in mutants(spec_doc) if m.operator == "dead-guard"}
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    killers = {r.id: set(r.killed_by) for r in report.results}
    assert {r.status for r in report.results} == {"killed"}
    assert {"estop-always-enabled", "no-dead-function"} <= killers["dead-guard:E_STOP"]
    assert {"no-dead-function", "goal-reachable"} <= killers["dead-guard:INSERT"]
    assert not killers["dead-guard:E_STOP"] & {"insert-only-when-truly-aligned", "estop-latch"}


def test_world_assumption_mutants_are_reported_apart(spec_doc: dict[str, Any]) -> None:
    wanted = {"drop-rule:focus-drift", "shift-constant:perception_bound_umx0.5"}
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    assert {r.id for r in report.survivors} == wanted
    assert {r.category for r in report.results} == {"assumption"}
    assert report.score == 1.0  # no design mutant among them: the score is over the design
    assert report.raw_score == 0.0
    art = report.artefact()
    assert art.assumption_only == 2 and art.non_equivalent == 0
    assert art.categories["assumption"]["survived"] == 2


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
    from medvla_safety.analysis.mutate import guard_direction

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


def test_survivors_are_labelled(spec_doc: dict[str, Any]) -> None:
    wanted = {
        "drop-rule:focus-drift",
        "shift-constant:hole_width_x_umx1.5",
        "shift-constant:tip_diameter_umx1.5",
    }
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    by_id = {r.id: r for r in report.results}
    assert by_id["drop-rule:focus-drift"].change == "dropped environment rule"
    assert by_id["drop-rule:focus-drift"].detail.startswith("no property relies")
    weakened = by_id["shift-constant:hole_width_x_umx1.5"]
    assert (weakened.category, weakened.status) == ("requirement", "survived")
    assert weakened.change == "weakened requirement constant"
    stricter = by_id["shift-constant:tip_diameter_umx1.5"]
    assert (stricter.category, stricter.status) == ("requirement", "killed")
    assert report.artefact().requirement_only == 2


# A small spec with a planted gap: nothing states that LOOK needs the level clause, so
# dropping it survives; 0.35 is not a float, so `level > level_min` is the same guard on
# every float; LOOK's `level: any` is no change (no rule constrains the next level).
def _camera_with_level() -> dict[str, Any]:
    """The recovery tests' camera spec, with a budget constant, a level and LOOK's guard on it."""
    from tests.prove.test_recovery import CAMERA as BASE

    doc = copy.deepcopy(BASE)
    doc["constants"] = {"level_min": 0.35, "budget": 3}
    doc["state"]["level"] = {"type": "real", "range": [0, 1]}
    doc["state"]["used"]["range"] = [0, "budget"]
    doc["functions"]["LOOK"].update(
        requires=["camera_ok", "level >= level_min", "used < budget"],
        effect={"level": "any", "used": "used + 1"},
    )
    doc["functions"]["RESTART"]["requires"] = "used < budget"
    doc["properties"] = [
        {"id": "look-needs-camera", "kind": "action", "function": "LOOK", "only_if": "camera_ok"},
        {**doc["properties"][0], "when": "not camera_ok and used < budget"},
    ]
    return doc


CAMERA = _camera_with_level()


def test_an_equivalent_mutant_is_excluded_with_its_proof() -> None:
    wanted = {"drop-effect:LOOK.level", "move-boundary:LOOK.requires[1]#1"}
    report = run_mutation(CAMERA, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    by_id = {r.id: r for r in report.results}
    assert {r.status for r in report.results} == {"equivalent"}
    rational = by_id["drop-effect:LOOK.level"].equivalence
    assert rational is not None and rational["verdict"] == "equivalent"
    assert rational["over"] == "rationals"
    assert rational["queries"] and all(q["answer"] == "unsat" for q in rational["queries"])
    assert all(len(q["smt2_sha256"]) == 64 for q in rational["queries"])
    floats = by_id["move-boundary:LOOK.requires[1]#1"].equivalence
    assert floats is not None and floats["over"] == "floats"
    assert any("LOOK's guard differs" in q["claim"] for q in floats["queries"])
    art = report.artefact()
    assert art.equivalent == 2 and art.non_equivalent == 0 and art.score == 1.0
    assert art.seed == 0


def test_a_planted_non_equivalent_survivor_is_reported() -> None:
    wanted = {"drop-clause:LOOK.requires[1]", "drop-clause:LOOK.requires[0]"}
    report = run_mutation(CAMERA, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    by_id = {r.id: r for r in report.results}
    planted = by_id["drop-clause:LOOK.requires[1]"]
    assert (planted.status, planted.category, planted.change) == (
        "survived",
        "design",
        "looser guard",
    )
    assert "REVIEW" in planted.detail
    assert planted.equivalence is not None
    assert planted.equivalence["verdict"] == "different"
    assert planted.equivalence["witness"]["part"] == "LOOK's guard differs in a reachable state"
    assert by_id["drop-clause:LOOK.requires[0]"].killed_by == ("look-needs-camera",)
    assert report.score == 0.5


def test_an_unknown_equivalence_never_excludes(monkeypatch: Any) -> None:
    from medvla_safety.analysis.prove import equivalence as eq

    def undecided(self: Any, mutant: Any, *, floats: bool = False) -> eq.EquivalenceProof:
        return eq.EquivalenceProof("unknown", "floats" if floats else "rationals")

    monkeypatch.setattr(eq.EquivalenceChecker, "check", undecided)
    report = run_mutation(
        CAMERA, executor=SerialExecutor(), only=lambda m: m.id == "drop-effect:LOOK.level"
    )
    assert report.results[0].status == "survived"  # not proved equivalent: it stays in
    assert report.score == 0.0


def test_cli_mutate_shows_equivalence_proofs_and_categories(tmp_path: Path) -> None:
    import yaml

    p = tmp_path / "camera.yaml"
    p.write_text(yaml.safe_dump(CAMERA))
    out = tmp_path / "m.json"
    r = CliRunner().invoke(
        app,
        ["mutate", str(p), "--executor", "serial", "--seed", "3", "--out", str(out)],
        env={"COLUMNS": "400"},
    )
    assert r.exit_code == 0, r.output
    assert "of non-equivalent mutants killed" in r.output
    assert "mutants proved equivalent (excluded from the score)" in r.output
    data = json.loads(out.read_text())
    # the printed proof is each query with Z3's answer (table cells wrap at the console width)
    proved = next(x for x in data["results"] if x["id"] == "move-boundary:LOOK.requires[1]#1")
    assert (
        "LOOK's guard differs in a reachable state" in proved["equivalence"]["queries"][-1]["claim"]
    )
    assert "unsat" in r.output and "equivalent over the" in " ".join(r.output.split())
    assert data["seed"] == 3
    assert data["equivalent"] >= 2 and data["non_equivalent"] > 0
    planted = next(x for x in data["results"] if x["id"] == "drop-clause:LOOK.requires[1]")
    assert planted["status"] == "survived" and planted["change"] == "looser guard"


def test_an_older_mutation_file_still_reads() -> None:
    from medvla_safety.analysis.mutate import MutationArtefact

    old = {
        "spec": {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64},
        "score": 0.5,
        "adjusted_score": 0.55,
        "stricter_survivors": 1,
        "results": [
            {"id": "a", "operator": "flip", "status": "killed"},
            {"id": "b", "operator": "flip", "status": "survived", "detail": "review"},
        ],
    }
    art = MutationArtefact.model_validate(old)
    assert art.counts["killed"] == 1 and art.results[1].category == "design"
    assert art.seed is None and art.equivalent is None and art.results[1].review


def test_a_mutant_that_only_removes_behaviour_is_still_killed_by_what_it_removes(
    spec_doc: dict[str, Any],
) -> None:
    # calibrating perception down to 0.175 makes the perception bound hold in more states:
    # fewer behaviours, so only the existential properties are proved — and recovery of
    # the alignment, which needs a run to exist, fails
    wanted = {"shift-constant:calibrated_exposure_lox0.5", "shift-constant:exposure_drift_maxx0.5"}
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    by_id = {r.id: r for r in report.results}
    for r in by_id.values():
        assert r.category == "assumption"
        assert r.equivalence is not None
        assert r.equivalence["included"]["verdict"] == "equivalent"
        assert r.equivalence["included"]["relation"] == "included"
    killed = by_id["shift-constant:calibrated_exposure_lox0.5"]
    assert killed.status == "killed" and killed.killed_by == ("alignment-recovers",)
    assert by_id["shift-constant:exposure_drift_maxx0.5"].status == "survived"


@pytest.mark.slow
def test_worker_processes_judge_as_the_serial_run_does(spec_doc: dict[str, Any]) -> None:
    """Started ahead, the workers give every mutant the verdict and killers a serial run does."""
    from medvla_safety.analysis.executor import LocalExecutor

    wanted = {
        "drop-clause:INSERT.requires[3]",  # design, killed
        "drop-effect:REINITIALIZE_RANGE.err_x_um",  # equivalent
        "shift-constant:exposure_drift_maxx1.5",  # assumption, survives
        "shift-constant:hole_width_x_umx0.5",  # requirement
        "clear-latch:RESTART_CAMERA.estop_latched",  # design, killed
    }

    def fates(report: Any) -> list[tuple[str, str, str, tuple[str, ...]]]:
        return [(r.id, r.status, r.category, r.killed_by) for r in report.results]

    serial = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    local = run_mutation(spec_doc, executor=LocalExecutor(2), only=lambda m: m.id in wanted)
    assert fates(local) == fates(serial)
    assert {r.status for r in serial.results} >= {"killed", "equivalent", "survived"}


# ---- issue 21: the time base and the shield are mutated too ---------------------------------


def test_a_longer_insertion_is_generated_and_killed(spec_doc: dict[str, Any]) -> None:
    """``duration_s.INSERT x 1.5`` fits the guard's margin (0.1 um/s x 4.975 s < 0.5 um), so
    only the stated drift allowance kills it; x 2 breaks the clearance itself."""
    wanted = {"scale-time:duration_s.INSERTx1.5", "scale-time:duration_s.INSERTx2"}
    assert wanted <= {m.id for m in mutants(spec_doc)}
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    by_id = {r.id: r for r in report.results}
    longer = by_id["scale-time:duration_s.INSERTx1.5"]
    assert (longer.status, longer.category) == ("killed", "design")
    assert longer.killed_by == ("insertion-drift-budget",)
    assert "1.875" in longer.description
    double = by_id["scale-time:duration_s.INSERTx2"]
    assert double.status == "killed"
    assert {"insert-only-when-truly-aligned", "insertion-drift-budget"} <= set(double.killed_by)
    art = report.artefact()
    assert art.non_equivalent == 2 and art.categories["design"]["killed"] == 2


def test_every_time_figure_is_scaled_and_proved_not_assumed_equivalent(
    spec_doc: dict[str, Any],
) -> None:
    """Figures come from the section's structure (an expression over constants too), and the
    transition-system equivalence, which no time figure enters, never clears one."""
    spec_doc["time"]["duration_s"]["ALIGN_NEEDLE"] = "tip_diameter_um / 20"
    ids = {m.id: m for m in mutants(spec_doc) if m.operator == "scale-time"}
    figures = {
        "max_state_age_s",
        "max_clock_skew_s",
        "drift_per_s.true_err_x_um",
        "drift_per_s.true_err_y_um",
        "duration_s.INSERT",
        "duration_s.ALIGN_NEEDLE",
    }
    assert set(ids) == {f"scale-time:{f}{t}" for f in figures for t in ("x1.5", "x2")}
    assert ids["scale-time:duration_s.ALIGN_NEEDLEx2"].doc["time"]["duration_s"][
        "ALIGN_NEEDLE"
    ] == ("(tip_diameter_um / 20) * 2")
    wanted = {
        "scale-time:max_clock_skew_sx1.5",  # 0.44 um of drift: inside the margin
        "scale-time:drift_per_s.true_err_y_umx1.5",
        "scale-time:duration_s.ALIGN_NEEDLEx1.5",  # nothing proves ALIGN_NEEDLE's window
    }
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    by_id = {r.id: r for r in report.results}
    assert by_id["scale-time:max_clock_skew_sx1.5"].killed_by == ("insertion-drift-budget",)
    assert (
        "insert-only-when-truly-aligned"
        in by_id["scale-time:drift_per_s.true_err_y_umx1.5"].killed_by
    )
    survivor = by_id["scale-time:duration_s.ALIGN_NEEDLEx1.5"]
    assert (survivor.status, survivor.category) == ("survived", "design")
    assert "REVIEW" in survivor.detail and survivor.equivalence is None
    assert report.score == pytest.approx(2 / 3)  # counted in the score, not reported apart


def test_shield_thresholds_are_scaled_and_only_the_filters_are_equivalent(
    spec_doc: dict[str, Any],
) -> None:
    ms = {m.id for m in mutants(spec_doc) if m.operator == "scale-shield"}
    assert {
        "scale-shield:heights.alignment_umx0.5",
        "scale-shield:heights.alignment_umx2",
        "scale-shield:deadband.dz_umx2",
        "scale-shield:event_thresholdx0.5",
    } <= ms
    assert not any("plane_um" in m for m in ms)  # 0 scaled is no change
    wanted = {
        "scale-shield:heights.alignment_umx0.5",
        "scale-shield:deadband.dz_umx2",
        "scale-shield:event_thresholdx2",  # 1.0: no threshold in [0, 1)
    }
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    by_id = {r.id: r for r in report.results}
    # the shield's requirements (docs/spec.md, Shield) name what the mapping must do at the
    # plant's heights: a zone below the plant's sight starts an insertion out of sight
    height = by_id["scale-shield:heights.alignment_umx0.5"]
    assert height.status == "invalid"
    assert "'insert-judged-while-sighted' is broken" in height.detail
    band = by_id["scale-shield:deadband.dz_umx2"]
    assert band.status == "equivalent" and band.equivalence is not None
    assert band.equivalence["check"].endswith("test_the_shield_forwards_only_what_it_judged")
    assert by_id["scale-shield:event_thresholdx2"].status == "invalid"
    assert report.artefact().non_equivalent == 0
    # without the requirements no property reads the heights: the mutant survives, for review
    bare = copy.deepcopy(spec_doc)
    del bare["shield"]["requirements"]
    report = run_mutation(
        bare,
        executor=SerialExecutor(),
        only=lambda m: m.id == "scale-shield:heights.alignment_umx0.5",
    )
    (height,) = report.results
    assert (height.status, height.category, height.change) == (
        "survived",
        "design",
        "changed shield threshold",
    )
    assert "REVIEW" in height.detail
    assert report.score == 0.0 and report.artefact().non_equivalent == 1


def test_shield_rules_are_dropped_one_by_one(spec_doc: dict[str, Any]) -> None:
    rules = spec_doc["shield"]["rules"]
    drops = [m for m in mutants(spec_doc) if m.operator == "drop-shield-rule"]
    assert [m.id for m in drops] == [f"drop-shield-rule:{i}" for i in range(len(rules))]
    assert all(m.doc["shield"]["rules"] == rules[:i] + rules[i + 1 :] for i, m in enumerate(drops))
    wanted = {"drop-shield-rule:0", "drop-shield-rule:2", "drop-shield-rule:3"}
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    by_id = {r.id: r for r in report.results}
    # a shield that can no longer issue a function, continues one no rule starts, or breaks one
    # of its requirements does not load (docs/spec.md, Shield): the mutant is invalid, for that
    start, below = by_id["drop-shield-rule:0"], by_id["drop-shield-rule:2"]
    assert start.status == "invalid" and "continues INSERT, but no rule starts it" in start.detail
    assert below.status == "invalid"
    assert "'no-lateral-move-out-of-sight' is broken" in below.detail
    align = by_id["drop-shield-rule:3"]
    assert align.status == "invalid" and "no shield rule starts ALIGN_NEEDLE" in align.detail
    assert report.artefact().non_equivalent == 0
    # without the requirements, a move below the alignment zone is ALIGN_NEEDLE and no property
    # reads what a command amounts to: the mutant survives, for review (docs/mutate.md)
    bare = copy.deepcopy(spec_doc)
    del bare["shield"]["requirements"]
    report = run_mutation(
        bare, executor=SerialExecutor(), only=lambda m: m.id == "drop-shield-rule:2"
    )
    (below,) = report.results
    assert (below.status, below.category, below.change) == (
        "survived",
        "design",
        "dropped shield rule",
    )
    assert "REVIEW" in below.detail
    assert report.score == 0.0 and report.artefact().non_equivalent == 1


def test_the_strength_leaf_counts_a_surviving_time_mutant(
    spec_doc: dict[str, Any], tmp_path: Path
) -> None:
    """Without the stated drift allowance a longer insertion survives, and the assurance
    case's strength leaf is no longer supported; with it, the leaf is."""
    from medvla_safety.outputs.assurance import Status, build_case

    wanted = {"scale-time:duration_s.INSERTx1.5", "scale-time:duration_s.INSERTx2"}
    weak = copy.deepcopy(spec_doc)
    weak["properties"] = [p for p in weak["properties"] if p["id"] != "insertion-drift-budget"]
    for doc, killed, status in ((weak, 1, Status.UNSUPPORTED), (spec_doc, 2, Status.SUPPORTED)):
        report = run_mutation(doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
        assert report.score == killed / 2
        folder = tmp_path / str(killed)
        folder.mkdir()
        (folder / "mutation.json").write_text(json.dumps(report.to_json()))
        case = build_case(load_spec(doc), folder, tests_dir=folder)
        (strength,) = [
            n.evidence for n in case.by_id.values() if n.evidence and n.evidence.kind == "strength"
        ]
        assert f"{killed} of 2 non-equivalent design mutants killed" in (
            strength.summary + strength.reason
        )
        supported = case.status("G-strength") is Status.SUPPORTED
        assert supported == (status is Status.SUPPORTED), case.why("G-strength")


def test_a_continuation_condition_is_mutated_and_killed_through_the_derived_invariant(
    spec_doc: dict[str, Any],
) -> None:
    """A ``continues`` rule's ``requires`` is mutated like a guard; the compiler's derived
    ``shield-continues-INSERT`` kills a dropped conjunct (``not estop_latched`` through
    ``insert-only-unlatched``)."""
    sites = {
        m.id: m.description for m in mutants(spec_doc) if m.id.startswith("drop-conjunct:shield")
    }
    assert len(sites) == 3 and any("drop 'not estop_latched'" in d for d in sites.values())
    wanted = {i for i, d in sites.items() if "not estop_latched" in d}
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id in wanted)
    (latched,) = report.results
    assert (latched.status, latched.change) == ("killed", "changed shield condition")
    assert latched.killed_by == ("shield-continues-INSERT",)


def test_a_definition_the_shield_reads_is_still_judged_on_floats(spec_doc: dict[str, Any]) -> None:
    """``vision_ready`` is read by the guards and by the shield's continues rule; its
    ``exposure > exposure_lo`` mutant is the same on every float, shield condition included
    (the same definition, evaluated on the same float states)."""
    wanted = "move-boundary:definitions.vision_ready#1"
    report = run_mutation(spec_doc, executor=SerialExecutor(), only=lambda m: m.id == wanted)
    (r,) = report.results
    assert (r.status, r.change) == ("equivalent", "equivalent on every float state")
    assert r.equivalence is not None and r.equivalence["over"] == "floats"
