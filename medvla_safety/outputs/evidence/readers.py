"""The evidence sections: proof results, certificate, spec strength, fuzzing and the audit log.

Each builder takes the parsed input (or None when the part is missing) and returns plain
values for the templates, with ``status`` telling whether the part ran.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from medvla_safety.analysis.mutate import STATUSES
from medvla_safety.analysis.prove.artefact import verdict_counts
from medvla_safety.analysis.prove.results import Verdict
from medvla_safety.outputs.evidence.inputs import Part, ReportInputs
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = [
    "audit_section",
    "cell",
    "certificate_section",
    "fuzz_section",
    "iso_time",
    "mutation_section",
    "not_run",
    "proof_section",
    "trace_table",
]

MUTANT_STATUSES = STATUSES


def not_run(part: Part) -> dict[str, Any]:
    """The section of a part that is missing or unreadable: it says so, and how to make it."""
    return {
        "status": "missing" if part.status == "missing" else "unreadable",
        "path": part.path,
        "error": part.error or "",
        "command": part.command,
    }


def cell(value: object) -> str:
    """A value for a table cell: booleans and numbers short but faithful."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        return text if len(text) <= 12 else f"{value:.8g}"
    return str(value)


def iso_time(seconds: object) -> str:
    """An epoch time in seconds as ISO 8601 UTC (or ``—``)."""
    if not isinstance(seconds, int | float) or isinstance(seconds, bool):
        return "—"
    return datetime.fromtimestamp(float(seconds), UTC).isoformat(timespec="seconds")


def trace_table(trace: Mapping[str, Any]) -> dict[str, Any]:
    """A trace (``Trace.to_json()``) as a table: a row per variable, a column per state.

    Changed values are marked, hidden (ground-truth) variables flagged, the actions given as
    the last row.
    """
    steps: Sequence[Mapping[str, Any]] = trace.get("steps") or []
    hidden = set(trace.get("hidden") or [])
    names: list[str] = list(steps[0].get("state", {})) if steps else []
    rows = []
    for name in names:
        cells = []
        prev: object = None
        for i, step in enumerate(steps):
            value = step.get("state", {}).get(name)
            cells.append({"text": cell(value), "changed": i > 0 and value != prev})
            prev = value
        rows.append({"name": name, "hidden": name in hidden, "cells": cells})
    return {
        "kind": trace.get("kind", ""),
        "from_init": bool(trace.get("from_init", True)),
        "header": [f"s{step.get('index', i)}" for i, step in enumerate(steps)],
        "rows": rows,
        "actions": [step.get("action") or "" for step in steps],
        "explanation": list(trace.get("explanation") or []),
    }


def proof_section(inputs: ReportInputs) -> dict[str, Any]:
    """Every property and well-formedness check with its verdict and evidence."""
    proof = inputs.proof()
    if proof is None:
        return not_run(inputs.part("proof"))
    results = []
    for r in proof.results:
        entry: dict[str, Any] = {
            "id": r.id,
            "kind": r.kind,
            "verdict": r.verdict.value,
            "message": r.message,
            "k": r.k,
            "depth": r.depth,
            "seconds": r.seconds,
            "core": list(r.core),
            # what the proof takes on trust about the world: assumptions and environment rules
            "assumptions": list(r.assumptions),
            "hazards": list(r.hazards),
            "requirement": (r.requirement or "").strip(),
            "reason_unknown": r.reason_unknown or "",
            "wf": r.wf,
            "trace": None,
            "witness": "",
        }
        if r.trace and r.verdict is not Verdict.PROVED:
            entry["trace"] = trace_table(r.trace)
        elif r.trace:
            actions = [s.get("action") for s in r.trace.get("steps", []) if s.get("action")]
            entry["witness"] = " → ".join(actions) if actions else "(the initial state)"
        if r.witnesses and r.verdict is Verdict.PROVED:
            entry["witness"] = f"a witness trace for each of {len(r.witnesses)} functions"
        results.append(entry)
    return {
        "status": "ok",
        "verdict": proof.verdict.value,
        "exit_code": proof.exit_code,
        "spec": proof.spec.to_json(),
        "solver": proof.solver,
        "seed": proof.seed,
        "timeout_ms": proof.timeout_ms,
        "k_max": proof.k_max,
        "bmc_depth": proof.bmc_depth,
        "seconds": proof.seconds,
        "created": proof.created,
        "tool_version": proof.tool_version,
        "counts": proof.counts,
        "properties": [r for r in results if not r["wf"]],
        "checks": [r for r in results if r["wf"]],
        "open": [r for r in results if r["verdict"] != "PROVED"],
    }


def certificate_section(inputs: ReportInputs, spec_sha256: str | None) -> dict[str, Any]:
    """The certificate summary: what it certifies, whether it is intact and matches."""
    from pydantic import ValidationError

    from medvla_safety.analysis.prove.certificate import Certificate

    part = inputs.part("certificate")
    data = part.data
    if data is None:
        return not_run(part)
    problems: list[str] = []
    intact: bool | None = None
    try:
        cert = Certificate.model_validate(data)
        intact = cert.content_sha256 == cert.computed_hash()
        if not intact:
            problems.append(
                "its content hash does not match its content: the certificate was altered"
            )
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first.get("loc", ()))
        problems.append(f"malformed: {first.get('msg')} at {where or 'top level'}")
    props = data.get("properties") or []
    certified = SpecRef.from_json(data["spec"] if isinstance(data.get("spec"), dict) else {})
    if spec_sha256 is not None and certified.sha256 != spec_sha256:
        problems.append("it certifies a different text of the spec (sha256 differs)")
    proof = inputs.proof()
    disagreements = []
    if proof is not None:
        proved = {k: v.value for k, v in proof.verdicts().items()}
        for p in props:
            pid = p.get("id")
            if pid in proved and proved[pid] != p.get("verdict"):
                disagreements.append(f"{pid}: certificate {p.get('verdict')}, proof {proved[pid]}")
        if disagreements:
            problems.append("its verdicts differ from proof.json")
    file = inputs.file(part.path)
    return {
        "status": "ok",
        "format": data.get("format", ""),
        "spec": certified.to_json(),
        "verdict": data.get("verdict", ""),
        "properties": len(props),
        "counts": verdict_counts(str(p.get("verdict")) for p in props),
        "not_proved": [
            f"{p.get('id')} ({p.get('verdict')})" for p in props if p.get("verdict") != "PROVED"
        ],
        "solver": data.get("solver", ""),
        "seed": data.get("seed"),
        "options": {
            "timeout_ms": data.get("timeout_ms"),
            "k_max": data.get("k_max"),
            "bmc_depth": data.get("bmc_depth"),
        },
        "created": data.get("created", ""),
        "tool_version": data.get("tool_version", ""),
        "content_sha256": data.get("content_sha256", ""),
        "file_sha256": file.sha256 if file else "",
        "intact": intact,
        "problems": problems,
        "disagreements": disagreements,
        "accepted": not problems and data.get("verdict") == "PROVED",
    }


def mutation_section(inputs: ReportInputs) -> dict[str, Any]:
    """The mutation score, counts, a table by operator, and the mutants to review."""
    mutation = inputs.mutation()
    if mutation is None:
        return not_run(inputs.part("mutation"))
    operators = [{"operator": op, **row} for op, row in sorted(mutation.by_operator().items())]

    def listed(status: str) -> list[dict[str, Any]]:
        return [
            {
                "id": r.id,
                "operator": r.operator,
                "description": r.description,
                "detail": r.detail,
                "review": r.review,
                "category": r.category,
                "change": r.change,
                "proof": _equivalence_lines(r.equivalence),
            }
            for r in mutation.with_status(status)
        ]

    return {
        "status": "ok",
        "spec": mutation.spec.to_json(),
        "score": mutation.score,
        "adjusted_score": mutation.adjusted_score,
        "stricter_survivors": mutation.stricter_survivors,
        "counts": {s: mutation.counts.get(s, 0) for s in MUTANT_STATUSES},
        "total": len(mutation.results),
        "seconds": mutation.seconds,
        "operators": operators,
        "survived": listed("survived"),
        "unknown": listed("unknown"),
        "invalid": listed("invalid"),
        "equivalent": listed("equivalent"),
        "raw_score": mutation.raw_score,
        "seed": mutation.seed,
        "categories": mutation.categories,
        "non_equivalent": mutation.non_equivalent,
        "requirement_only": mutation.requirement_only,
        "assumption_only": mutation.assumption_only,
    }


def _equivalence_lines(proof: Mapping[str, Any] | None) -> list[str]:
    """An equivalence proof as lines: the verdict, then each query and Z3's answer."""
    if not proof:
        return []
    head = f"{proof.get('verdict', '?')} over the {proof.get('over', '?')}"
    lines = [head + (f" ({proof['method']})" if proof.get("method") else "")]
    lines += [f"{q.get('claim', '?')}? {q.get('answer', '?')}" for q in proof.get("queries", [])]
    if proof.get("lemmas"):
        lines.append("states: the original's invariants " + ", ".join(proof["lemmas"]))
    return lines


def _state_text(state: Mapping[str, Any] | None) -> str:
    if not state:
        return "—"
    return ", ".join(f"{k} = {cell(v)}" for k, v in state.items())


def _case_summary(root: Path, relative: str) -> dict[str, Any]:
    entry: dict[str, Any] = {"path": relative, "kind": "?", "about": ""}
    try:
        data = json.loads((root / relative).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        entry["about"] = "unreadable"
        return entry
    if isinstance(data, dict):
        entry["kind"] = data.get("kind", "?")
        if data.get("finding"):
            entry["about"] = str(data["finding"])
        elif data.get("function"):
            violated = ", ".join(data.get("violated") or [])
            entry["about"] = f"{data['function']} at cycle {data.get('cycle', '?')}" + (
                f" (would violate {violated})" if violated else ""
            )
    return entry


def fuzz_section(inputs: ReportInputs) -> dict[str, Any]:
    """State fuzzing, scenario fuzzing, guard-condition coverage and the case files."""
    fuzz = inputs.fuzz()
    if fuzz is None:
        section = not_run(inputs.part("fuzz"))
        section["cases"] = [_case_summary(inputs.root, c) for c in inputs.cases]
        return section
    states = fuzz.states
    state_view: dict[str, Any] | None = None
    if states is not None:
        state_view = {
            "decisions": states.decisions,
            "seconds": states.seconds,
            "throughput": states.throughput,
            "by_function": [{"function": f, **v} for f, v in states.by_function.items()],
            "findings": [
                {
                    "key": f.get("key", ""),
                    "function": f.get("function") or "",
                    "clause": f.get("clause") or "",
                    "count": f.get("count", 0),
                    "first_index": f.get("first_index"),
                    "target": f.get("target") or "",
                    "state": _state_text(f.get("shrunk") or f.get("example")),
                    "shrunk": f.get("shrunk") is not None,
                    "raw": str(f.get("raw") or ""),
                }
                for f in states.findings
            ],
            "invalid_checked": states.invalid_states.checked,
            "invalid_accepted": [_state_text(s) for s in states.invalid_states.accepted],
            "origins": states.origins,
        }
    scenarios = fuzz.scenarios
    scenario_view: dict[str, Any] | None = None
    if scenarios is not None:

        def events(items: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
            return [
                {
                    "cycle": e.get("cycle"),
                    "function": e.get("function", ""),
                    "violated": ", ".join(e.get("violated") or []),
                    "faults": ", ".join(
                        f"{f.get('kind')}@{f.get('start')}" for f in e.get("faults") or []
                    ),
                    "reasons": "; ".join(
                        str(r.get("message", r)) if isinstance(r, Mapping) else str(r)
                        for r in e.get("reasons") or []
                    ),
                    "seed": e.get("seed"),
                }
                for e in items
            ]

        scenario_view = {
            "episodes": scenarios.episodes,
            "seconds": scenarios.seconds,
            "outcomes": scenarios.outcomes,
            "rejections": scenarios.rejections,
            "unsafe_if_ungated": events(scenarios.unsafe_if_ungated),
            "unsafe_executed": events(scenarios.unsafe_executed),
            "budget_exhausted": scenarios.budget_exhausted,
            "crashes": [
                c.get("error", json.dumps(c, default=str)) if isinstance(c, Mapping) else str(c)
                for c in scenarios.crashes
            ],
        }
    coverage = fuzz.coverage
    return {
        "status": "ok",
        "gate_failed": fuzz.gate_failed,
        "spec": fuzz.spec.to_json(),
        "policy": fuzz.policy,
        "seed": fuzz.seed,
        "workers": fuzz.workers,
        "seconds": fuzz.seconds,
        "states": state_view,
        "scenarios": scenario_view,
        "coverage": {
            "ratio": coverage.get("ratio"),
            "atoms": [
                {
                    "condition": a.get("condition", ""),
                    "sites": list(a.get("sites") or []),
                    "seen_true": bool(a.get("seen_true")),
                    "seen_false": bool(a.get("seen_false")),
                }
                for a in coverage.get("atoms") or []
            ],
        },
        "cases": [_case_summary(inputs.root, c) for c in inputs.cases],
    }


def audit_section(
    inputs: ReportInputs, certificate_sha256: str | None, spec_sha256: str | None
) -> dict[str, Any]:
    """The audit log verified (records, allowed/rejected, resets, first problem) and summarised."""
    from medvla_safety.runtime.audit import verify_log

    part = inputs.part("audit")
    if not part.ok:
        return not_run(part)
    path = inputs.root / part.path
    result = verify_log(path)
    allowed_by: Counter[str] = Counter()
    rejected_by: Counter[str] = Counter()
    certificates: Counter[str] = Counter()
    spec_hashes: Counter[str] = Counter()
    operators: list[str] = []
    # the tables cover the same records as the verified counts: those before the first problem
    last = result.problem.line - 1 if result.problem is not None else None
    with path.open("rb") as fh:
        for lineno, raw in enumerate(fh, start=1):
            if last is not None and lineno > last:
                break
            try:
                rec = json.loads(raw)
            except ValueError:
                continue
            if not isinstance(rec, dict):
                continue
            spec = rec.get("spec")
            if isinstance(spec, dict):
                spec_hashes[str(spec.get("sha256"))] += 1
            if rec.get("kind") == "reset":
                operators.append(f"{rec.get('operator')}: {rec.get('reason')}")
                continue
            if rec.get("kind") != "decision":
                continue
            certificates[str(rec.get("certificate"))] += 1
            decision = rec.get("decision") or {}
            if decision.get("allowed") is True:
                allowed_by[str(decision.get("function"))] += 1
            else:
                for reason in decision.get("reasons") or [{}]:
                    rejected_by[f"{reason.get('check', '?')}/{reason.get('code', '?')}"] += 1
    problem = result.problem
    file = inputs.file(part.path)
    return {
        "status": "ok",
        "ok": result.ok,
        "records": result.records,
        "kinds": result.kinds,
        "allowed": result.allowed,
        "rejected": result.rejected,
        "resets": result.resets,
        "specs": list(result.specs),
        "first_time": iso_time(result.first_time),
        "last_time": iso_time(result.last_time),
        "problem": None
        if problem is None
        else {
            "kind": problem.kind,
            "line": problem.line,
            "sequence": problem.sequence,
            "message": problem.message,
        },
        "allowed_by_function": dict(allowed_by.most_common()),
        "rejected_by_reason": dict(rejected_by.most_common()),
        "certificates": [
            {
                "sha256": sha,
                "decisions": n,
                "matches": certificate_sha256 is not None and sha == certificate_sha256,
                "unverified": sha == "None",
            }
            for sha, n in certificates.most_common()
        ],
        "spec_matches": spec_sha256 is None or set(spec_hashes) <= {spec_sha256},
        "resets_by": operators,
        "file_sha256": file.sha256 if file else "",
    }
