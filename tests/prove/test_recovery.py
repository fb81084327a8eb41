"""The ``recovery`` property kind: from every degraded state the function can restore readiness."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml
from typer.testing import CliRunner

from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.results import Verdict
from medvla_safety.errors import SpecError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec, load_spec

CAMERA: dict[str, Any] = {
    "schema_version": 2,
    "id": "camera-v1",
    "version": "1.0.0",
    "task": {"halt": "STOP", "goal": "LOOK", "instructions": ["Look."]},
    "state": {
        "camera_ok": {"type": "bool"},
        "used": {"type": "int", "kind": "controlled", "range": [0, 3], "initial": 0},
    },
    "functions": {
        "LOOK": {"category": "action_execution", "requires": ["camera_ok", "used < 3"]},
        "RESTART": {
            "category": "state_management",
            "requires": "used < 3",
            "effect": {"camera_ok": "any", "used": "used + 1"},
        },
        "STOP": {"category": "safety_control", "requires": "true"},
    },
    "environment": [{"id": "camera-may-fail", "rule": "next(camera_ok) implies camera_ok"}],
    "properties": [
        {
            "id": "camera-recovers",
            "kind": "recovery",
            "function": "RESTART",
            "when": "not camera_ok and used < 3",
            "restores": "camera_ok",
        }
    ],
}


def camera(**changes: Any) -> dict[str, Any]:
    doc = copy.deepcopy(CAMERA)
    for path, value in changes.items():
        node: Any = doc
        *head, last = path.split(".")
        for key in head:
            node = node[key]
        if value is None:
            del node[last]
        else:
            node[last] = value
    return doc


def test_a_restart_that_may_succeed_proves() -> None:
    r = prove(load_spec(CAMERA)).result("camera-recovers")
    assert r.verdict is Verdict.PROVED, r.message
    assert r.parts[0].method == "recovery" and r.parts[0].depth == 1


def test_a_restart_that_can_never_succeed_is_refuted_with_a_trace() -> None:
    spec = load_spec(camera(**{"functions.RESTART.effect.camera_ok": None}))
    r = prove(spec).result("camera-recovers")
    assert r.verdict is Verdict.REFUTED
    assert r.trace is not None and not r.trace.from_init
    first, last = r.trace.steps[0], r.trace.steps[-1]
    assert first.state["camera_ok"] is False and first.action == "RESTART"
    assert last.state["camera_ok"] is False  # the restart ran and the camera stayed down
    assert "no run of at most 1 RESTART step(s) restores readiness" in r.message
    assert any("RESTART" in line for line in r.trace.explanation)


def test_a_restart_that_is_not_enabled_is_refuted() -> None:
    spec = load_spec(camera(**{"functions.RESTART.requires": "camera_ok and used < 3"}))
    r = prove(spec).result("camera-recovers")
    assert r.verdict is Verdict.REFUTED
    assert r.trace is not None and "RESTART is not enabled in s0" in r.trace.explanation


def test_within_counts_steps() -> None:
    # the restart only works from the second try on: within 1 is refuted, within 2 proved
    doc = camera()
    doc["state"]["tried"] = {"type": "bool", "kind": "controlled", "initial": False}
    doc["functions"]["RESTART"] = {
        "category": "state_management",
        "requires": "true",
        "effect": {"camera_ok": "tried", "tried": True},
    }
    doc["properties"][0]["when"] = "not camera_ok and not tried"
    one = prove(load_spec(doc)).result("camera-recovers")
    assert one.verdict is Verdict.REFUTED, one.message
    doc["properties"][0]["within"] = 2
    two = prove(load_spec(doc)).result("camera-recovers")
    assert two.verdict is Verdict.PROVED, two.message


def test_an_empty_when_is_refuted_as_vacuous() -> None:
    doc = camera()
    doc["properties"][0]["when"] = "not camera_ok and camera_ok"
    r = prove(load_spec(doc)).result("camera-recovers")
    assert r.verdict is Verdict.REFUTED and r.message.startswith("vacuous")


def test_recovery_fields_are_checked() -> None:
    bad = camera()
    bad["properties"][0]["function"] = "RESTRAT"
    try:
        load_spec(bad)
    except SpecError as exc:
        assert "did you mean 'RESTART'" in str(exc)
    else:  # pragma: no cover - the load must fail
        raise AssertionError("an unknown function was accepted")
    bad = camera()
    bad["properties"][0]["within"] = 0
    try:
        load_spec(bad)
    except SpecError as exc:
        assert "within" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("within 0 was accepted")


def test_the_shipped_spec_recovers_from_every_degraded_state(spec: Spec) -> None:
    report = prove(spec)
    kinds = {r.id: r for r in report.results if r.kind == "recovery"}
    assert set(kinds) == {
        "camera-recovers",
        "range-recovers",
        "exposure-recovers",
        "focus-recovers",
        "alignment-recovers",
    }
    assert all(r.verdict is Verdict.PROVED for r in kinds.values()), kinds


def test_cli_prove_refutes_a_camera_that_never_restarts(tmp_path: Path) -> None:
    p = tmp_path / "camera.yaml"
    p.write_text(yaml.safe_dump(camera(**{"functions.RESTART.effect.camera_ok": None})))
    r = CliRunner().invoke(app, ["prove", str(p)])
    assert r.exit_code == 1, r.output
    assert "camera-recovers" in r.output and "REFUTED" in r.output
    ok = tmp_path / "ok.yaml"
    ok.write_text(yaml.safe_dump(CAMERA))
    assert CliRunner().invoke(app, ["prove", str(ok)]).exit_code == 0
