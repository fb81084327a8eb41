"""The report's assurance-case section: the GSN argument, its figures and its gaps.

The case is built by :func:`medvla_safety.outputs.assurance.build_case` from the same inputs folder
(with ``junit.xml`` there, the tests' outcomes); its figures are SVG drawn without a plotting
library, so they are made here with the rest of the section.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from medvla_safety.outputs.evidence.inputs import ReportInputs
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["assurance_section"]

_CHECKS = ("proof", "recheck", "wf", "tests", "campaign", "trials")
"""Evidence kinds that are checks: one failed, UNKNOWN or stale turns the summary red (missing
evidence, fuzz coverage gaps and spec-strength shortfalls make it a warning)."""


def assurance_section(
    found: ReportInputs, spec: Spec | None, tests_dir: Path | None
) -> dict[str, Any]:
    """The argument's standing, a hazard → risk control → verification table, figures, gaps."""
    from medvla_safety.outputs.assurance import AssuranceError, Status, build_case
    from medvla_safety.outputs.assurance.build import CLAUSES, JUNIT
    from medvla_safety.outputs.assurance.figure import data_uri, overview_svg, strategy_svg
    from medvla_safety.outputs.assurance.gsn2x import GSN2X_VERSION

    if spec is None:
        return {"status": "missing", "reason": "the spec could not be loaded"}
    try:
        case = build_case(spec, found, tests_dir=tests_dir)
    except AssuranceError as exc:
        return {"status": "unreadable", "reason": str(exc)}

    def evidence_rows(goal_id: str) -> list[dict[str, Any]]:
        rows = []
        for g in case.children(goal_id):
            sn = next(iter(case.children(g.id)), None)
            ev = sn.evidence if sn is not None else None
            rows.append(
                {
                    "id": g.id,
                    "kind": ev.kind if ev is not None else "",
                    "status": case.status(g.id).value,
                    "state": case.evidence_state(ev) if ev is not None else "missing",
                    "text": ""
                    if ev is None
                    else ev.summary
                    if case.evidence_counts(ev)
                    else ev.reason
                    if ev.state != "ok"
                    else f"made for another spec text (sha256 {ev.spec_sha256})",
                    "source": ev.source if ev is not None else "",
                }
            )
        return rows

    failed = sorted(
        {
            n.evidence.kind
            for n in case.nodes
            if n.evidence is not None
            and n.evidence.kind in _CHECKS
            and case.evidence_state(n.evidence) in ("failed", "unknown", "stale")
        }
    )
    root = case.by_id[case.root]
    strategies = []
    for sid in root.supported_by:
        s = case.by_id[sid]
        strategies.append(
            {
                "id": sid,
                "text": s.text,
                "context": [case.by_id[c].text for c in s.in_context_of],
                "status": case.status(sid).value,
                "goals": [
                    {
                        "id": g.id,
                        "text": g.text,
                        "status": case.status(g.id).value,
                        "assumptions": [case.by_id[a].text for a in g.in_context_of],
                        "evidence": evidence_rows(g.id),
                    }
                    for g in case.children(sid)
                ],
                "figure": data_uri(strategy_svg(case, sid)),
            }
        )
    return {
        "status": "ok",
        "top": case.status(case.root).value,
        "supported": case.supported,
        "failed": failed,
        "top_text": root.text,
        "counts": case.counts(),
        "strategies": strategies,
        "overview": data_uri(overview_svg(case)),
        "gaps": [
            {"id": n.id, "text": n.text, "why": case.why(n.id)}
            for n in case.gaps()
            if n.type != "Solution"
        ],
        "undeveloped": Status.UNDEVELOPED.value,
        "clauses": dict(CLAUSES),
        "gsn2x_version": GSN2X_VERSION,
        "junit": JUNIT,
        "seconds": case.seconds,
        "nodes": len(case.nodes),
    }
