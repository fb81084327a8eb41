"""The benchmark scripts run (their figures are printed, not asserted)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "benchmarks"


def _run(*args: str, timeout: int = 300) -> str:
    out = subprocess.run(
        [sys.executable, "-W", "error", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_gpu_config_is_the_3b_architecture() -> None:
    torch = pytest.importorskip("torch")
    transformers = pytest.importorskip("transformers")
    bench = _load("gpu_qwen25vl_3b")
    config = transformers.Qwen2_5_VLConfig.from_dict(bench.QWEN25_VL_3B)
    with torch.device("meta"):
        model = transformers.Qwen2_5_VLForConditionalGeneration(config)
    n = sum(p.numel() for p in model.parameters())
    assert 3.7e9 < n < 3.8e9  # Qwen2.5-VL-3B: 3.75 B parameters
    assert config.text_config.rope_parameters["mrope_section"] == [16, 24, 24]
    assert len(bench.QWEN_SPECIALS) == 22


def test_gpu_benchmark_without_cuda_exits_cleanly() -> None:
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("a GPU is present; the full benchmark is not a unit test")
    out = _run(str(BENCH / "gpu_qwen25vl_3b.py"), timeout=120)
    assert "no CUDA device" in out


@pytest.mark.slow
def test_gpu_benchmark_smoke_on_cpu() -> None:
    pytest.importorskip("xgrammar")
    out = _run(str(BENCH / "gpu_qwen25vl_3b.py"), "--smoke", "--decisions", "1")
    assert "allowed & well-formed: 1/1" in out and "grammar overhead" in out


@pytest.mark.slow
def test_vlm_latency_benchmark() -> None:
    pytest.importorskip("xgrammar")
    out = _run(str(BENCH / "vlm_latency.py"), "--repeats", "1")
    assert "prompt length:" in out and "constraint overhead" in out


def _evaluation_with_mistakes() -> tuple[dict[str, Any], dict[str, dict[str, str]]]:
    """Three wrong replies: one on the reader's wrong verdict, one the model's, one unreadable."""
    state = {
        "camera_ok": True, "exposure": 0.5, "focus": 0.9, "range_initialized": True,
        "err_x_um": 7.9, "err_y_um": 1.0, "estop_latched": False, "phase": "aligning",
        "inserted": False, "rounds_used": 1,
    }  # fmt: skip
    # the truth: 7.9 µm is outside the 7.5 µm window, so the expert aligns
    aligned = ("roi reading: exposure 0.50, brightness is fine; focus 0.90, sharp; "
               "err_x_um = 7.4, err_y_um = 1.0, needle is aligned")  # fmt: skip
    mistakes = [
        {"id": "a", "function": "INSERT", "reading": aligned},  # the reader's wrong verdict
        {"id": "b", "function": "ADJUST_FOCUS", "reading": aligned},  # the model's own
        {"id": "c", "function": "INSERT", "reading": "roi reading: unreadable"},
    ]
    evaluation = {
        "spec": {"id": "electrode-implantation-v1"},
        "metrics": {"samples": 10},
        "mistakes": mistakes,
    }
    return evaluation, {k: {"state": json.dumps(state)} for k in "abc"}


def test_reader_verdicts_tells_a_misreading_from_a_wrong_decision() -> None:
    evaluation, rows = _evaluation_with_mistakes()
    counts = _load("reader_verdicts").classify(evaluation, rows)
    assert counts == {"follows the reader": 1, "the model's own": 1, "unreadable": 1}


def test_reader_verdicts_script_reads_an_evaluation_and_its_set(tmp_path: Path) -> None:
    import datasets

    evaluation, rows = _evaluation_with_mistakes()
    table = {"id": list(rows), "state": [r["state"] for r in rows.values()]}
    datasets.DatasetDict({"test": datasets.Dataset.from_dict(table)}).save_to_disk(
        str(tmp_path / "data" / "dataset")
    )
    (tmp_path / "eval.json").write_text(json.dumps(evaluation), encoding="utf-8")
    out = _run("benchmarks/reader_verdicts.py", str(tmp_path / "eval.json"), str(tmp_path / "data"),
               "test")  # fmt: skip
    assert "3 wrong of 10; follows the reader 1, the model's own 1, unreadable 1" in out
