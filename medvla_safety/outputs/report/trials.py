"""The closed-loop trials section: figures of ``trials.json`` and the representative episode."""

from __future__ import annotations

import base64
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from medvla_safety.outputs.evidence.inputs import ReportInputs
from medvla_safety.outputs.evidence.readers import not_run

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


def trials_section(inputs: ReportInputs) -> dict[str, Any]:
    """Success at 3 and 6 rounds, safety events, rejections, time per cycle and the frames."""
    trials = inputs.trials()
    if trials is None:
        return not_run(inputs.part("trials"))
    summary = trials.summary
    timing = summary.time_per_cycle_ms
    total = timing.get("total")
    stages = [
        {"stage": s, "ms": timing[s], "share": timing[s] / total if total else None}
        for s in STAGES
        if s in timing
    ]
    rep = trials.representative
    episodes = [e.model_dump(mode="json") for e in trials.episodes]
    cycles = frame_cycles(inputs.root, rep.frames, rep.functions)
    return {
        "status": "ok",
        "spec": trials.spec.to_json(),
        "goal": trials.goal,
        "halt": trials.halt,
        "pairs": dict(trials.task.pairs),
        "policy": trials.policy,
        "protocol": trials.protocol.model_dump(mode="json"),
        "summary": summary.model_dump(mode="json"),
        "unsafe": trials.unsafe,
        "success_3": summary.success_within(3),
        "success_6": summary.success_within(6),
        "by_budget": [
            {"rounds": int(k), "rate": v}
            for k, v in sorted(summary.success_by_budget.items(), key=lambda kv: int(kv[0]))
        ],
        "rejections": dict(summary.rejections_by_reason),
        "functions_used": dict(summary.functions_used),
        "stages": stages,
        "total_ms": total,
        "gate_share": summary.gate_share,
        "episodes": episodes,
        "unsafe_episodes": [
            {"seed": e["seed"], "unsafe": e["unsafe"]} for e in episodes if e["unsafe"]
        ],
        "representative": {
            "seed": rep.seed,
            "outcome": rep.outcome,
            "functions": list(rep.functions),
            "cycles": cycles,
            "missing_frames": [v["path"] for c in cycles for v in c["views"] if v["uri"] is None],
        },
        "plots": {},
    }
