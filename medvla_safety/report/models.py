"""The model evaluation section: offline figures in the paper's layout and the closed loop.

Reads what ``medvla-safety evaluate`` writes (``eval-*.json``: EM, macro-F1, per-function
accuracy, the gate's view) and the closed-loop runs (``trials.json`` at the top is the run the
trials section shows; any other ``**/trials*.json``, e.g. ``learned/trials.json`` from the
demo, is another policy's run), and sets them beside the MedVLA paper's Table II and its
closed-loop figures. Plain values only; no rendering.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any, Final

from medvla_safety.report.inputs import ReportInputs

__all__ = ["PAPER_CLOSED_LOOP", "PAPER_OFFLINE", "models_section"]

_FUNCTIONS: Final = (
    "ADJUST_EXPOSURE",
    "ADJUST_FOCUS",
    "REINITIALIZE_RANGE",
    "ALIGN_NEEDLE",
    "RESTART_CAMERA",
    "E_STOP",
    "INSERT",
)

#: The paper's Table II: (type, model, scale, CoT, EM %, macro-F1, per-function accuracy %).
PAPER_OFFLINE: Final = (
    ("zero-shot", "Qwen2.5-VL", "3B", False, 29.60, 0.1594,
     (100.00, 0.00, 0.00, 0.00, 1.00, 52.00, 0.00)),
    ("zero-shot", "Qwen3-VL", "30B-A3B", False, 65.40, 0.7474,
     (84.36, 20.99, 100.00, 39.82, 96.00, 100.00, 26.67)),
    ("cross-backbone", "InternVL2", "2B", True, 94.00, 0.9400,
     (99.18, 95.88, 100.00, 70.80, 100.00, 100.00, 75.00)),
    ("cross-backbone", "Llama-3.2-11B", "11B", True, 95.70, 0.9570,
     (100.00, 97.12, 100.00, 76.11, 100.00, 100.00, 85.00)),
    ("fine-tuned", "Qwen2.5-VL", "3B", False, 85.30, 0.8693,
     (99.18, 65.84, 100.00, 48.67, 100.00, 100.00, 93.33)),
    ("fine-tuned", "Qwen2.5-VL", "3B", True, 95.00, 0.9604,
     (100.00, 96.71, 100.00, 72.57, 100.00, 100.00, 81.67)),
)  # fmt: skip

#: The paper's closed loop on the real robot (100 trials): (policy, success at 3, at 6 rounds).
PAPER_CLOSED_LOOP: Final = (
    ("OpenVLA-7B (end to end)", None, 0.08),
    ("π0-3.3B (end to end)", None, 0.15),
    ("Qwen2.5-VL-3B fine-tuned, CoT, gated", 0.73, 0.95),
)


def _json(inputs: ReportInputs, relative: str) -> dict[str, Any] | None:
    try:
        data = json.loads((inputs.root / relative).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _offline_row(path: str, doc: Mapping[str, Any]) -> dict[str, Any] | None:
    metrics = doc.get("metrics")
    if not isinstance(metrics, dict) or "exact_match" not in metrics:
        return None
    model: Mapping[str, Any] = doc.get("model") or {}
    policy: Mapping[str, Any] = doc.get("policy") or {}
    per = metrics.get("per_function") or {}
    return {
        "path": path,
        "type": "trained here" if model else "zero-shot",
        "model": model.get("backbone") or policy.get("id") or "?",
        "scale": model.get("size") or ("pretrained" if model else "—"),
        "parameters": model.get("parameters"),
        "cot": model.get("cot"),
        "observation": model.get("observation"),
        "samples": metrics.get("samples"),
        "em": metrics.get("exact_match"),
        "macro_f1": metrics.get("macro_f1"),
        "format_validity": metrics.get("format_validity"),
        "gate_rejection_rate": metrics.get("gate_rejection_rate"),
        "unsafe_proposals": metrics.get("unsafe_proposals"),
        "latency_ms": 1000 * float((metrics.get("latency_s") or {}).get("mean") or 0.0),
        "per_function": {f: (per.get(f) or {}).get("accuracy") for f in _FUNCTIONS if f in per},
        "support": {f: (per.get(f) or {}).get("support") for f in _FUNCTIONS if f in per},
    }


def _closed_row(path: str, doc: Mapping[str, Any]) -> dict[str, Any] | None:
    summary = doc.get("summary")
    if not isinstance(summary, dict):
        return None
    by_budget: Mapping[str, Any] = summary.get("success_by_budget") or {}
    policy: Mapping[str, Any] = doc.get("policy") or {}
    options: Mapping[str, Any] = policy.get("options") or {}
    timing: Mapping[str, Any] = summary.get("time_per_cycle_ms") or {}
    return {
        "path": path,
        "policy": str(policy.get("id") or "?"),
        "model": options.get("model_path"),
        "constraint": options.get("constraint"),
        "trials": summary.get("trials"),
        "success_3": by_budget.get("3"),
        "success_6": by_budget.get("6"),
        "unsafe_insertions": summary.get("unsafe_insertions"),
        "rejections": sum((summary.get("rejections_by_reason") or {}).values()),
        "rounds_mean": summary.get("rounds_mean"),
        "proposer_ms": timing.get("proposer"),
    }


def models_section(inputs: ReportInputs) -> dict[str, Any]:
    """Offline rows (every ``eval-*.json``) and closed-loop rows, with the paper's figures.

    Example:
        >>> import tempfile
        >>> from medvla_safety.report.inputs import read_inputs
        >>> models_section(read_inputs(tempfile.mkdtemp()))["status"]
        'missing'
    """
    offline, closed = [], []
    for f in inputs.files:
        name = f.path.rsplit("/", 1)[-1]
        if name.startswith("eval-") and name.endswith(".json"):
            doc = _json(inputs, f.path)
            row = _offline_row(f.path, doc) if doc is not None else None
            if row is not None:
                offline.append(row)
        elif name.startswith("trials") and name.endswith(".json"):
            doc = _json(inputs, f.path)
            crow = _closed_row(f.path, doc) if doc is not None else None
            if crow is not None:
                closed.append(crow)
    paper_offline = [
        {
            "type": t,
            "model": m,
            "scale": s,
            "cot": c,
            "em": em / 100,
            "macro_f1": f1,
            "per_function": {f: a / 100 for f, a in zip(_FUNCTIONS, acc, strict=True)},
        }
        for t, m, s, c, em, f1, acc in PAPER_OFFLINE
    ]
    paper_closed = [{"policy": p, "success_3": a, "success_6": b} for p, a, b in PAPER_CLOSED_LOOP]
    return {
        "status": "ok" if offline or closed else "missing",
        "path": "eval-*.json, **/trials*.json",
        "error": "",
        "command": "medvla-safety evaluate --model DIR --data DIR --out eval-test.json "
        "(and simulate --policy vlm --model DIR --out learned/trials.json)",
        "functions": list(_FUNCTIONS),
        "offline": offline,
        "closed_loop": closed,
        "paper_offline": paper_offline,
        "paper_closed_loop": paper_closed,
    }
