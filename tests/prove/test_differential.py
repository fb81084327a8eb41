"""Differential testing: prove (Z3), certify (cvc5) and the explicit-state oracle agree.

A deterministic slice of random specs (``medvla_safety.analysis.testing.specs``) runs here; the
campaign of 10,000 is ``benchmarks/differential.py``. A disagreement an open issue explains
(``known_bug``) is tolerated here and pinned by a strict xfail in ``test_regressions.py``;
any other fails, and Hypothesis shrinks the spec to a minimal one.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings

from medvla_safety.analysis.testing.differential import Disagreement, compare, known_bug
from medvla_safety.analysis.testing.specs import specs
from medvla_safety.runtime.spec import load_spec


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(specs())
def test_the_three_witnesses_agree_on_random_specs(doc: dict[str, Any]) -> None:
    spec = load_spec(doc)
    got = compare(spec)
    new = [d for d in got.disagreements if known_bug(spec, d) is None]
    assert not new, "\n\n".join(
        f"{d.kind} {d.property_id}\nprover: {d.prover}\noracle: {d.oracle}\ncertify: {d.certify}"
        for d in new
    )


FALSE_INVARIANT = {
    "id": "flip-v1",
    "schema_version": 2,
    "version": "1.0.0",
    "task": {"halt": "STEP", "goal": "STEP", "instructions": ["Go."]},
    "state": {"x": {"type": "int", "kind": "controlled", "range": [0, 2], "initial": 0}},
    "functions": {
        "STEP": {"category": "action_execution", "requires": "x < 2", "effect": {"x": "x + 1"}}
    },
    "properties": [{"id": "low", "kind": "invariant", "always": "x <= 1"}],
}


def _doctored(monkeypatch: pytest.MonkeyPatch, edit: Any) -> list[Disagreement]:
    import medvla_safety.analysis.prove as prove_pkg

    real = prove_pkg.prove

    def fake(spec: Any, *args: Any, **kwargs: Any) -> Any:
        report = real(spec, *args, **kwargs)
        return replace(report, results=tuple(edit(r) for r in report.results))

    monkeypatch.setattr(prove_pkg, "prove", fake)
    return list(compare(load_spec(FALSE_INVARIANT), certify_proofs=False).disagreements)


def test_a_false_proved_verdict_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    from medvla_safety.analysis.prove import Verdict

    found = _doctored(
        monkeypatch,
        lambda r: replace(r, verdict=Verdict.PROVED, trace=None) if r.id == "low" else r,
    )
    assert [(d.kind, d.property_id) for d in found] == [("false-proved", "low")]
    assert [s.state["x"] for s in found[0].path] == [0, 1, 2]
    assert known_bug(load_spec(FALSE_INVARIANT), found[0]) is None


def test_a_counterexample_that_is_no_path_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    from medvla_safety.analysis.prove.results import Trace, TraceStep

    def skip_a_step(r: Any) -> Any:
        if r.id != "low" or r.trace is None:
            return r
        steps = (TraceStep(0, {"x": 0}, "STEP"), TraceStep(1, {"x": 2}, None))
        return replace(r, trace=Trace(r.trace.kind, steps, True))

    found = _doctored(monkeypatch, skip_a_step)
    assert [(d.kind, d.property_id) for d in found] == [("bad-counterexample", "low")]
    assert "step 0: STEP cannot lead to state 1" in found[0].oracle


def test_an_honest_report_agrees() -> None:
    got = compare(load_spec(FALSE_INVARIANT))
    assert got.verdicts["low"] == "REFUTED" and got.outcomes["low"] == "violated"
    assert got.disagreements == () and got.obligations > 0


def test_the_campaign_script_runs_and_finds_no_disagreement(tmp_path: Path) -> None:
    """``benchmarks/differential.py`` at 20 specs: its figures, and no disagreement."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run(
        [
            *(sys.executable, "-W", "error", str(root / "benchmarks" / "differential.py")),
            *("--n", "20", "--seed", "1", "--out", str(tmp_path / "out")),
        ],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
        env={**os.environ, "PYTHONPATH": str(root)},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert re.search(r"20 specs in [\d.]+ s: [\d.]+ specs/s", done.stdout), done.stdout
    assert "specs with a disagreement: 0 (0 not explained)" in done.stdout, done.stdout
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["specs"] == 20
