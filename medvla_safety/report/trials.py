"""The closed-loop trials section: figures of ``trials.json`` and the representative episode."""

from __future__ import annotations

import base64
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from medvla_safety.report.evidence import not_run
from medvla_safety.report.inputs import ReportInputs

__all__ = ["frame_cycles", "trials_section"]

_FRAME = re.compile(r"c(\d+)_cam(\d+)\.[A-Za-z]+$")
_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".svg": "image/svg+xml"}
STAGES = ("render", "perception", "proposer", "gate", "step")


def _data_uri(root: Path, relative: str) -> str | None:
    """The frame as a data URI, or None when it is missing or outside the inputs directory."""
    path = (root / relative).resolve()
    mime = _MIME.get(path.suffix.lower())
    if mime is None or not path.is_relative_to(root.resolve()) or not path.is_file():
        return None
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def frame_cycles(
    root: Path, frames: Sequence[str], functions: Sequence[str | None]
) -> list[dict[str, Any]]:
    """The representative episode's frames grouped cycle by cycle, as the paper's Fig. 4.

    Frames named ``c{cycle}_cam{camera}.png`` are grouped by their cycle; other names are
    taken two (the two camera views) per cycle, in order. Cycle ``i`` is labelled with the
    ``i``-th function executed, when there is one.
    """
    grouped: dict[int, dict[int, str]] = {}
    for i, rel in enumerate(frames):
        m = _FRAME.search(rel)
        cycle, cam = (int(m.group(1)), int(m.group(2))) if m else (i // 2, i % 2)
        grouped.setdefault(cycle, {})[cam] = rel
    out = []
    for n, cycle in enumerate(sorted(grouped)):
        views = []
        for cam in sorted(grouped[cycle]):
            rel = grouped[cycle][cam]
            views.append({"camera": cam, "path": rel, "uri": _data_uri(root, rel)})
        out.append(
            {
                "cycle": cycle,
                "function": functions[n] if n < len(functions) and functions[n] else "",
                "views": views,
            }
        )
    return out


def _rate(by_budget: Mapping[str, Any], rounds: int) -> float | None:
    value = by_budget.get(str(rounds))
    return float(value) if isinstance(value, int | float) else None


def trials_section(inputs: ReportInputs) -> dict[str, Any]:
    """Success at 3 and 6 rounds, safety events, rejections, time per cycle and the frames."""
    part = inputs.part("trials")
    data = part.data
    if data is None:
        return not_run(part)
    summary: Mapping[str, Any] = data.get("summary") or {}
    by_budget: Mapping[str, Any] = summary.get("success_by_budget") or {}
    timing: Mapping[str, Any] = summary.get("time_per_cycle_ms") or {}
    total = timing.get("total")
    stages = [
        {
            "stage": s,
            "ms": timing.get(s),
            "share": (timing.get(s) or 0.0) / total
            if isinstance(total, int | float) and total
            else None,
        }
        for s in STAGES
        if s in timing
    ]
    rep: Mapping[str, Any] = data.get("representative") or {}
    episodes: list[Mapping[str, Any]] = list(data.get("episodes") or [])
    cycles = frame_cycles(inputs.root, rep.get("frames") or [], rep.get("functions") or [])
    return {
        "status": "ok",
        "spec": data.get("spec") or {},
        "policy": data.get("policy") or {},
        "protocol": data.get("protocol") or {},
        "summary": dict(summary),
        "success_3": _rate(by_budget, 3),
        "success_6": _rate(by_budget, 6),
        "by_budget": [
            {"rounds": int(k), "rate": v}
            for k, v in sorted(by_budget.items(), key=lambda kv: int(kv[0]))
        ],
        "rejections": dict(summary.get("rejections_by_reason") or {}),
        "functions_used": dict(summary.get("functions_used") or {}),
        "stages": stages,
        "total_ms": total,
        "gate_share": summary.get("gate_share"),
        "episodes": episodes,
        "unsafe_episodes": [
            {"seed": e.get("seed"), "unsafe": e.get("unsafe")} for e in episodes if e.get("unsafe")
        ],
        "representative": {
            "seed": rep.get("seed"),
            "outcome": rep.get("outcome", ""),
            "functions": list(rep.get("functions") or []),
            "cycles": cycles,
            "missing_frames": [v["path"] for c in cycles for v in c["views"] if v["uri"] is None],
        },
        "plots": {},
    }
