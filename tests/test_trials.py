"""The trials protocol and the simulate command, on the kinematic fake plant."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from medvla_safety.cli import app
from medvla_safety.plugins import create_proposer
from medvla_safety.testing import FakePlant, ScriptProposer
from medvla_safety.trials import default_gate, run_trials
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
    assert s["trials"] == 30 and s["unsafe_insertions"] == 0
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
    assert ep["seed"] == 5 and len(ep["true_error_um"]) == len(ep["measured_error_um"])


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
        return [e["true_error_um"][0] for e in r.to_json()["episodes"]]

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
    assert s["unsafe_insertions"] == 0 and s["handovers"] >= 9
    assert s["rejections_by_reason"]["guard/precondition-false"] >= 9


def test_simulate_command(tmp_path: Path) -> None:
    out = tmp_path / "trials.json"
    audit = tmp_path / "audit.jsonl"
    r = CliRunner().invoke(
        app,
        [
            "simulate",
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
    r = CliRunner().invoke(app, ["simulate", "--plant", "nope"])
    assert r.exit_code == 64
    r = CliRunner().invoke(app, ["simulate", "--plant", "fake", "--fault", "bad"])
    assert r.exit_code == 64
