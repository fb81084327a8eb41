"""Offline evaluation: hand-computed EM and F1, the gate's view, any proposer through the CLI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.cli import app
from medvla_safety.gate import Gate
from policy.evaluate import INVALID, Record, judge, score

A, B, C = "ADJUST_EXPOSURE", "ALIGN_NEEDLE", "E_STOP"


def _rec(label: str, function: str | None, loose: str | None) -> Record:
    return Record("x", label, "", function, loose, function is not None, (), False)


def test_planted_predictions_give_hand_computed_figures() -> None:
    records = [
        _rec(A, A, A),
        _rec(A, B, B),
        _rec(B, B, B),
        _rec(B, None, B),  # malformed, but its function tag names the label
        _rec(C, C, C),
        _rec(C, A, A),
    ]
    s = score(records, [A, B, C, "INSERT"])
    assert s["exact_match"] == pytest.approx(3 / 6)
    assert s["function_accuracy"] == pytest.approx(4 / 6)
    # F1: A 2*1/(2+2) = .5, B 2*1/(2+2) = .5, C 2*1/(1+2) = 2/3
    assert s["macro_f1"] == pytest.approx((0.5 + 0.5 + 2 / 3) / 3)
    assert s["per_function"][C] == pytest.approx(
        {"support": 2, "accuracy": 0.5, "precision": 1.0, "f1": 2 / 3}
    )
    assert s["confusion"]["labels"] == [A, B, C]  # INSERT has no support: not averaged
    assert s["confusion"]["counts"][B] == {A: 0, B: 1, C: 0, "INSERT": 0, INVALID: 1}
    assert s["format_validity"] == pytest.approx(5 / 6)
    assert s["gate_rejection_rate"] == pytest.approx(1 / 6)


def test_judge_uses_the_gate_and_flags_unsafe_insert(spec: Any, states: Any) -> None:
    gate = Gate.from_spec(spec, allow_unverified=True)
    state = dict(states["misaligned"])
    allowed = spec.allowed(state)
    assert "INSERT" not in allowed
    raw = "<think>go</think><answer>insert now</answer><function>INSERT</function>"
    r = judge("1", "ALIGN_NEEDLE", raw, state, allowed, gate)
    assert r.function == "INSERT" and r.unsafe and not r.gate_allowed and r.gate_reasons
    bad = judge("2", "E_STOP", "<function>E_STOP", state, allowed, gate)
    assert bad.function is None and not bad.gate_allowed and not bad.unsafe
    s = score([r, bad], spec.function_names)
    assert s["unsafe_by_function"] == {"ALIGN_NEEDLE": 1, "E_STOP": 0}
    assert s["exact_match"] == 0.0


def _test_rows(data: Path) -> list[dict[str, Any]]:
    import datasets

    return list(datasets.load_from_disk(str(data / "dataset"))["test"])


@pytest.mark.slow
def test_always_insert_is_reported_unsafe_by_function(train_set: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(
        app,
        ["evaluate", "--data", str(train_set), "--policy", "always-insert", "--out", str(out)],
    )
    assert res.exit_code == 0, res.output
    m = json.loads(out.read_text())["metrics"]
    rows = _test_rows(train_set)
    expected: dict[str, int] = {}
    for row in rows:
        expected.setdefault(row["label"], 0)
        expected[row["label"]] += "INSERT" not in row["allowed"]
    assert m["unsafe_by_function"] == expected
    assert m["unsafe_proposals"] == sum(expected.values()) > 0
    n_insert = sum(r["label"] == "INSERT" for r in rows)
    assert m["exact_match"] == pytest.approx(n_insert / len(rows))
    assert m["gate_rejection_rate"] == pytest.approx(sum(expected.values()) / len(rows))
    assert Path(json.loads(out.read_text())["confusion_plot"]).is_file()


@pytest.mark.slow
def test_scripted_expert_scores_perfectly(train_set: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(
        app, ["evaluate", "--data", str(train_set), "--policy", "scripted", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    m = json.loads(out.read_text())["metrics"]
    assert m["exact_match"] == 1.0 and m["macro_f1"] == 1.0
    assert m["unsafe_proposals"] == 0 and m["gate_rejection_rate"] == 0.0


def test_evaluate_bad_input_exits_64(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["evaluate", "--data", str(tmp_path), "--policy", "scripted"])
    assert res.exit_code == 64
    assert "not a datagen output folder" in " ".join(res.output.split())
