"""The demo's learned step end to end, on tiny settings (fake plant, a handful of rows)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.slow
def test_learned_demo_writes_every_artefact_and_the_report_reads_them(tmp_path: Path) -> None:
    import torch

    from medvla_policy.learned_demo import learned_demo
    from medvla_safety.analysis.prove import prove
    from medvla_safety.analysis.prove.certificate import Certificate
    from medvla_safety.outputs.report.content import report_content
    from medvla_safety.runtime.spec import load_spec

    spec = load_spec("electrode-implantation-v1")
    cert = Certificate.from_report(prove(spec))
    lines: list[str] = []
    torch.set_num_threads(2)
    try:
        result = learned_demo(
            tmp_path, spec=spec, certificate=cert, samples=40, epochs=1, trials=2, plant="fake",
            threads=1, say=lines.append,
        )  # fmt: skip
        assert torch.get_num_threads() == 1  # demo --threads 1 reached the learned step's torch
    finally:
        torch.set_num_threads(1)
    root = tmp_path / "learned"
    assert (root / "model" / "medvla_model.json").is_file()
    offline = json.loads((root / "eval-test.json").read_text())
    assert offline["metrics"]["samples"] > 0 and offline["model"]["cot"] is True
    assert result["closed_loop"]["trials"] == 2
    assert result["closed_loop"]["unsafe_goal"] == 0  # the gate stops every mistake
    assert any("closed loop" in line for line in lines)
    models = report_content(tmp_path, spec=spec.id)["models"]
    assert models["status"] == "ok"
    assert [r["path"] for r in models["offline"]] == ["learned/eval-test.json"]
    row = models["offline"][0]
    assert (row["backbone"], row["model"]) == ("qwen2.5-vl", "Qwen2.5-VL")
    assert row["paper"]["label"] == "Qwen2.5-VL 3B, CoT, fine-tuned"
    assert [r["path"] for r in models["closed_loop"]] == ["learned/trials.json"]
    assert models["paper_closed_loop"][-1]["success_6"] == 0.95


def test_learned_demo_refuses_fewer_than_one_thread_before_any_work(tmp_path: Path) -> None:
    from medvla_policy.learned_demo import learned_demo

    with pytest.raises(ValueError, match="threads must be at least 1"):
        learned_demo(tmp_path, spec=None, certificate=None, threads=0)
    assert not (tmp_path / "learned").exists()
