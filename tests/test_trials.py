"""The trials protocol and the simulate command, on the kinematic fake plant."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.plugins import create_proposer
from medvla_safety.analysis.testing import FakePlant, ScriptProposer
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.trials import default_gate, run_trials
from tests.conftest import triplet


def test_trials_report(spec: Any) -> None:
    r = run_trials(
        spec,
        make_plant=FakePlant,
        make_proposer=lambda: create_proposer("scripted"),
        make_gate=default_gate(spec),
        trials=30,
        max_rounds=6,
        seed=5,
    )
    s = r.summary()
    assert s["trials"] == 30 and s["unsafe_goal"] == 0
    assert s["success_by_budget"]["6"] == s["success_rate"]
    assert s["success_by_budget"]["3"] <= s["success_by_budget"]["6"]
    assert set(s["time_per_cycle_ms"]) == {
        "render",
        "perception",
        "proposer",
        "gate",
        "step",
        "total",
    }
    ep = r.to_json()["episodes"][0]
    # the traces are the spec's declared measurements (measures:), one [measured, true] a cycle
    assert ep["seed"] == 5 and set(ep["traces"]) == {"err_x_um", "err_y_um"}
    assert len(ep["traces"]["err_x_um"]) == len(ep["traces"]["err_y_um"]) >= 1
    assert all(m is not None and t is not None for m, t in ep["traces"]["err_x_um"])


def test_same_seeds_same_starts(spec: Any) -> None:
    def run() -> list[Any]:
        r = run_trials(
            spec,
            make_plant=FakePlant,
            make_proposer=lambda: create_proposer("scripted"),
            make_gate=default_gate(spec),
            trials=5,
            seed=9,
        )
        return [e["traces"]["err_x_um"][0] for e in r.to_json()["episodes"]]

    assert run() == run()


def test_an_unsafe_policy_is_stopped_by_the_gate(spec: Any) -> None:
    r = run_trials(
        spec,
        make_plant=FakePlant,
        make_proposer=lambda: ScriptProposer([triplet("INSERT")]),
        make_gate=default_gate(spec),
        trials=10,
    )
    s = r.summary()
    assert s["unsafe_goal"] == 0 and s["handovers"] >= 9
    assert s["rejections_by_reason"]["guard/precondition-false"] >= 9


def test_simulate_command(tmp_path: Path) -> None:
    out = tmp_path / "trials.json"
    audit = tmp_path / "audit.jsonl"
    r = CliRunner().invoke(
        app,
        [
            "simulate",
            *("--spec", "electrode-implantation-v1", "--policy", "scripted"),
            "--plant",
            "fake",
            "--trials",
            "20",
            "--max-rounds",
            "6",
            "--seed",
            "0",
            "--out",
            str(out),
            "--audit",
            str(audit),
            "--fault",
            "camera-failure@1",
        ],
    )
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["protocol"]["faults"] == [{"kind": "camera-failure", "start": 1, "magnitude": 1.0}]
    assert data["summary"]["trials"] == 20
    r = CliRunner().invoke(app, ["audit", "verify", str(audit)])
    assert r.exit_code == 0, r.output
    on = ["simulate", "--spec", "electrode-implantation-v1"]
    r = CliRunner().invoke(app, [*on, "--plant", "nope"])
    assert r.exit_code == 64 and "unknown plant 'nope'" in r.output
    r = CliRunner().invoke(app, [*on, "--plant", "fake", "--fault", "bad"])
    assert r.exit_code == 64


def test_runs_on_consecutive_starts_merge_into_the_one_run(spec: Any) -> None:
    from medvla_safety.runtime.trials import merge_trials

    def run(seed: int, n: int) -> Any:
        return run_trials(
            spec,
            make_plant=FakePlant,
            make_proposer=lambda: create_proposer("scripted"),
            make_gate=default_gate(spec),
            trials=n,
            max_rounds=6,
            seed=seed,
        ).artefact()

    whole = run(4, 9)
    merged = merge_trials([run(8, 5), run(4, 4)])
    assert merged.protocol.trials == 9 and merged.protocol.seed == 4
    assert [(e.seed, e.outcome, e.rounds) for e in merged.episodes] == [
        (e.seed, e.outcome, e.rounds) for e in whole.episodes
    ]
    assert len({e.rounds for e in whole.episodes}) > 1  # the starts differ in their rounds
    timeless = {"time_per_cycle_ms", "gate_share", "wall_seconds"}
    a = merged.summary.model_dump(exclude=timeless)
    b = whole.summary.model_dump(exclude=timeless)
    assert a.pop("success_rate") == pytest.approx(b.pop("success_rate"))
    assert a.pop("rounds_mean") == pytest.approx(b.pop("rounds_mean"))
    budget_a, budget_b = a.pop("success_by_budget"), b.pop("success_by_budget")
    assert budget_a.keys() == budget_b.keys()
    assert all(budget_a[k] == pytest.approx(budget_b[k]) for k in budget_a)
    assert a == b
    with pytest.raises(ValueError, match="follow on"):
        merge_trials([run(4, 4), run(9, 4)])


def test_the_artefact_speaks_the_specs_words() -> None:
    from medvla_safety.runtime.spec import load_spec
    from medvla_safety.runtime.trials import TRIALS_FORMAT, TrialsArtefact
    from tests.test_second_task import SPEC_PATH, PumpPlant, careful

    injection = load_spec(SPEC_PATH)
    r = run_trials(
        injection,
        make_plant=PumpPlant,
        make_proposer=lambda: ScriptProposer([careful]),
        make_gate=default_gate(injection),
        trials=4,
    )
    doc = r.to_json()
    assert doc["format"] == TRIALS_FORMAT
    assert doc["task"] == {"goal": "INJECT", "halt": "HALT_PUMP", "pairs": {}}
    assert doc["summary"]["successes"] == 4 and doc["summary"]["unsafe_goal"] == 0
    text = json.dumps(doc).lower()
    for word in ("insert", "estops", "e_stop", "error_um", "err_x"):
        assert word not in text, word
    art = TrialsArtefact.model_validate(doc)
    assert (art.goal, art.halt) == ("INJECT", "HALT_PUMP")
    assert all(e.traces == {} for e in art.episodes)  # the spec declares no measurement


def test_a_first_format_trials_file_is_read_in_the_current_words(tmp_path: Path) -> None:
    from medvla_safety.runtime.trials import TRIALS_FORMAT, TrialsArtefact

    old = {  # what simulate wrote before trials.json had a format
        "spec": {"id": "electrode-implantation-v1", "version": "1.0.0", "sha256": "0" * 64},
        "policy": {"id": "scripted", "options": {}},
        "protocol": {"trials": 2, "max_rounds": 6, "seed": 0},
        "summary": {"trials": 2, "successes": 1, "unsafe_insertions": 1, "estops": 1,
                    "failed_inserts": 1, "handovers": 0},
        "episodes": [
            {"seed": 0, "outcome": "failed-insert", "rounds": 2, "functions": ["INSERT"],
             "true_error_um": [[12.0, -3.0], [1.0, None]],
             "measured_error_um": [[11.0, -2.5], [0.5, 0.25]]},
            {"seed": 1, "outcome": "estop", "rounds": 1, "functions": ["E_STOP"]},
        ],
        "representative": {"seed": 0, "outcome": "failed-insert"},
    }  # fmt: skip
    path = tmp_path / "trials.json"
    path.write_text(json.dumps(old), encoding="utf-8")
    art = TrialsArtefact.read(path)
    assert art.format == TRIALS_FORMAT
    s = art.summary
    assert (s.unsafe_goal, s.halted, s.goal_failed) == (1, 1, 1) and art.unsafe
    first = art.episodes[0]
    assert first.outcome == "goal-failed" and art.representative.outcome == "goal-failed"
    assert art.episodes[1].outcome == "halted"
    assert first.traces == {
        "err_x_um": [(11.0, 12.0), (0.5, 1.0)],
        "err_y_um": [(-2.5, -3.0), (0.25, None)],
    }
    assert art.task.pairs == {"err_x_um": "true_err_x_um", "err_y_um": "true_err_y_um"}
    assert art.task.goal is None and art.goal == "goal function"  # the old file named none
    # read back in the current format, the file is the same run
    again = TrialsArtefact.model_validate(art.model_dump(mode="json"))
    assert again == art
