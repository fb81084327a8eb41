"""``wf:steps-complete`` finds a blocked step: no tactic's quantifier elimination is trusted."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove import Verdict, prove
from medvla_safety.analysis.prove.encoding import Encoding
from medvla_safety.analysis.prove.recovery import eliminate
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import load_spec

STOP = {"category": "action_execution", "requires": "true"}


def blocked(
    state: dict[str, Any], functions: dict[str, Any], env: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    return {
        "id": "blocked-v1",
        "schema_version": 2,
        "version": "1.0.0",
        "task": {"halt": "STOP", "goal": "STOP", "instructions": ["Go."]},
        "state": state,
        "functions": {"STOP": STOP, **functions},
        "environment": env or [],
        "properties": [],
    }


def counter(hi: int) -> dict[str, Any]:
    return {"type": "int", "kind": "controlled", "range": [0, hi], "initial": 0}


BLOCKED: dict[str, tuple[dict[str, Any], str, dict[str, Any]]] = {
    # a budget that runs out: USE at used = 1 would need used = 2, outside the domain
    "budget": (
        blocked(
            {"used": counter(1)},
            {
                "USE": {
                    "category": "action_execution",
                    "requires": "true",
                    "effect": {"used": "used + 1"},
                }
            },
        ),
        "USE",
        {"used": 1},
    ),
    # an INSERT that is never enabled on a run, but blocked in the state its guard admits
    "insert": (
        blocked(
            {"depth": counter(1), "ok": {"type": "bool"}},
            {
                "INSERT": {
                    "category": "action_execution",
                    "requires": ["ok", "depth == 1"],
                    "effect": {"depth": "depth + 1"},
                }
            },
        ),
        "INSERT",
        {"depth": 1, "ok": True},
    ),
    # a state-only environment rule that the effect's result breaks
    "rule": (
        blocked(
            {
                "a": {"type": "bool", "kind": "controlled", "initial": False},
                "b": {"type": "bool", "kind": "controlled", "initial": True},
            },
            {"SET": {"category": "action_execution", "requires": "true", "effect": {"a": True}}},
            [{"id": "not-both", "rule": "not (a and b)"}],
        ),
        "SET",
        {"a": False, "b": True},
    ),
}


@pytest.mark.parametrize("case", sorted(BLOCKED))
def test_a_blocked_step_is_refuted(case: str) -> None:
    doc, function, where = BLOCKED[case]
    r = prove(load_spec(doc)).result("wf:steps-complete")
    assert r.verdict is Verdict.REFUTED, r.message
    assert r.trace is not None
    (step,) = r.trace.steps
    assert step.action == function
    assert {n: step.state[n] for n in where} == where


@pytest.mark.parametrize("case", sorted(BLOCKED))
def test_prove_fails_on_a_blocked_step(case: str, tmp_path: Path) -> None:
    path = tmp_path / "blocked.yaml"
    path.write_text(yaml.safe_dump(BLOCKED[case][0]))
    r = CliRunner().invoke(app, ["prove", str(path), "--format", "json"])
    assert r.exit_code == 1, r.output
    verdicts = {x["id"]: x["verdict"] for x in json.loads(r.output)["results"]}
    assert verdicts["wf:steps-complete"] == "REFUTED"


def test_elimination_keeps_what_the_quantifier_says() -> None:
    enc = Encoding(load_spec(BLOCKED["budget"][0]))
    p, m = z3.Int("p", enc.ctx), z3.Int("m", enc.ctx)
    # Z3 5.4's qe2 and qe_rec give true here; qe gives m <= 1
    for order in (("qe2",), ("qe_rec",), ("qe",), ("qe2", "qe", "qe_rec")):
        result = eliminate(enc, z3.Exists([p], z3.And(p == m, p <= 1)), 10_000, order)
        s = z3.Solver(ctx=enc.ctx)
        s.add(result != (m <= 1))
        assert s.check() == z3.unsat, (order, result)
