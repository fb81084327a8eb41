"""Scenario fuzzing, case files and replay, and parallel campaigns."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.executor import LocalExecutor
from medvla_safety.analysis.fuzz import Budget, read_case, replay, run_fuzz, run_scenario_campaign
from medvla_safety.analysis.fuzz.cases import trace_case, write_case
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.testing import FakePlantFactory, ScriptProposer
from medvla_safety.outputs.cli import app
from tests.conftest import triplet
from tests.test_loop import expert


def test_scenarios_aim_at_uncovered_conditions(spec: Any) -> None:
    r = run_scenario_campaign(
        spec, lambda: ScriptProposer([expert]), FakePlantFactory(), episodes=30, seed=2
    )
    assert r.episodes == 30
    assert not r.unsafe_executed and not r.crashes
    kinds = {f["kind"] for c in r.cases for f in c["faults"]}
    assert kinds, "faults were chosen"
    assert sum(r.outcomes.values()) == 30


def test_rejections_record_what_would_have_been_unsafe(spec: Any) -> None:
    r = run_scenario_campaign(
        spec,
        lambda: ScriptProposer([triplet("INSERT")]),
        FakePlantFactory(start_error_um=150.0),
        episodes=5,
        seed=0,
    )
    assert r.rejections.get("guard/precondition-false", 0) >= 5
    assert r.unsafe_if_ungated
    # the misaligned INSERT breaks the clearance and, with it, the stated drift allowance
    assert r.unsafe_if_ungated[0]["violated"] == [
        "insert-only-when-truly-aligned",
        "insertion-drift-budget",
    ]


def test_fuzz_writes_cases_that_replay(spec: Any, tmp_path: Path) -> None:
    report = run_fuzz(
        spec,
        {"id": "always-insert"},
        budget=Budget(decisions=400),
        seed=1,
        plant={"kind": "fake", "options": {}},
        episodes=3,
        out=tmp_path,
    )
    assert report.cases
    data = json.loads((tmp_path / "fuzz.json").read_text())
    assert data["states"]["decisions"] == 400
    for path in report.cases[:4] + report.cases[-2:]:
        result = replay(path)
        assert result.reproduced, (path, result.expected, result.got)


def test_a_refuted_proof_replays_in_the_plant(mutate: Any, tmp_path: Path) -> None:
    broken = mutate(
        lambda d: d["functions"]["INSERT"].update(
            requires=["active", "vision_ready", "range_initialized"]
        )
    )
    report = prove(broken)
    r = report.result("insert-only-when-truly-aligned")
    path = write_case(trace_case(broken, r, plant="fake"), tmp_path, "trace")
    case = read_case(path)
    assert case.kind == "trace" and case.steps[-1]["action"] == "INSERT"
    result = replay(path)
    assert result.reproduced, result.got
    assert result.got["steps"][-1]["allowed"] is True  # the broken gate lets it through
    assert result.got["steps"][-1]["ok"] is False  # and the needle hits the electrode


def test_a_changed_spec_refuses_old_cases(spec: Any, tmp_path: Path) -> None:
    report = run_fuzz(
        spec,
        {"id": "always-insert"},
        budget=Budget(decisions=200),
        seed=1,
        modes=("state",),
        out=tmp_path,
    )
    data = json.loads(Path(report.cases[0]).read_text())
    data["spec"]["sha256"] = "0" * 64
    Path(report.cases[0]).write_text(json.dumps(data))
    from medvla_safety.errors import MedVLAError

    with pytest.raises(MedVLAError, match="changed since the case was recorded"):
        replay(report.cases[0])


def test_parallel_workers_merge(spec: Any) -> None:
    report = run_fuzz(
        spec,
        {"id": "random", "options": {"seed": 3}},
        budget=Budget(decisions=2000),
        modes=("state",),
        executor=LocalExecutor(2),
        workers=2,
    )
    assert report.states is not None and report.states.decisions == 2000
    assert report.coverage["ratio"] == 1.0


def test_cli_fuzz_and_replay(tmp_path: Path) -> None:
    r = CliRunner().invoke(
        app,
        [
            "fuzz",
            *("--spec", "electrode-implantation-v1"),
            "--policy",
            "always-insert",
            "--plant",
            "fake",
            "--budget",
            "300",
            "--episodes",
            "2",
            "--executor",
            "serial",
            "--jobs",
            "1",
            "--out",
            str(tmp_path),
            "--format",
            "json",
        ],
    )
    assert r.exit_code == 0, r.output
    cases = sorted((tmp_path / "cases").glob("*.json"))
    assert cases
    r = CliRunner().invoke(app, ["replay", str(cases[0])])
    assert r.exit_code == 0, r.output
    assert "reproduced" in r.output


@pytest.mark.slow
def test_ray_executor_runs_a_campaign(spec: Any, tmp_path: Path, monkeypatch: Any) -> None:
    pytest.importorskip("ray")
    import tempfile

    import ray

    from medvla_safety.analysis.executor import RayExecutor

    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    short = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # unix socket paths must be short
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=short)
    try:
        report = run_fuzz(
            spec,
            {"id": "random"},
            budget=Budget(decisions=1000),
            modes=("state",),
            executor=RayExecutor(),
            workers=2,
        )
        assert report.states is not None and report.states.decisions == 1000
    finally:
        ray.shutdown()


def test_every_decision_can_be_recorded(spec: Any, tmp_path: Path) -> None:
    report = run_fuzz(
        spec,
        {"id": "random", "options": {"seed": 2}},
        budget=Budget(decisions=300),
        modes=("state",),
        out=tmp_path,
        record=True,
    )
    lines = (tmp_path / "decisions-0.jsonl").read_text().splitlines()
    assert len(lines) == 300 == report.states.decisions  # type: ignore[union-attr]
    first = json.loads(lines[0])
    assert first["origin"] == "guided" and {"state", "raw", "allowed", "reasons"} <= set(first)
