"""What the report says, gathered from the inputs as plain values (no rendering).

:func:`report_content` reads the inputs directory, resolves the spec, and builds every
section. It imports none of the report's optional dependencies: the plots are added when
rendering.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from medvla_safety.errors import SpecError
from medvla_safety.outputs.evidence.inputs import ReportInputs, read_inputs
from medvla_safety.outputs.evidence.provenance import (
    code_version,
    distribution_version,
    platform_summary,
    third_party,
)
from medvla_safety.outputs.evidence.readers import (
    audit_section,
    certificate_section,
    fuzz_section,
    mutation_section,
    proof_section,
)
from medvla_safety.outputs.evidence.traceability import (
    evidence_tests_dir,
    project_path,
    traceability,
)
from medvla_safety.outputs.report.assurance import assurance_section
from medvla_safety.outputs.report.spec_view import spec_view
from medvla_safety.outputs.report.trials import trials_section
from medvla_safety.runtime.spec.compiled import Spec
from medvla_safety.runtime.spec.ref import SpecRef

__all__ = [
    "SECTIONS",
    "SECTION_GROUP",
    "content_for",
    "plugin_section",
    "report_content",
    "resolve_spec",
]

SECTION_GROUP = "medvla_safety.report_sections"
"""The entry-point group of the sections other packages provide (``models``: the policy side's
model evaluation): each names a callable ``(ReportInputs) -> dict`` whose dict has at least
``status`` (``ok``, ``missing`` or ``unreadable``), ``path``, ``error`` and ``command``."""

SECTIONS = (
    ("identification", "Identification"),
    ("spec", "The spec"),
    ("proof", "Proof results"),
    ("strength", "Spec strength (mutation analysis)"),
    ("fuzzing", "Fuzzing"),
    ("trials", "Closed-loop trials"),
    ("models", "Model evaluation"),
    ("traceability", "Traceability matrix"),
    ("assurance", "Assurance case (GSN)"),
    ("third-party", "Third-party software"),
    ("audit", "Audit log"),
)
"""(id, title) of every section, in order; each is in the report, run or not."""


def plugin_section(name: str, inputs: ReportInputs, spec: Spec | None = None) -> dict[str, Any]:
    """The section ``name`` as its registered provider builds it (never raises).

    The provider is called as ``provider(inputs, spec=spec)`` when the report has a spec (it
    may set figures only the spec's task has beside it), else ``provider(inputs)``. No
    provider, or one that fails, gives a section that says so (status ``unreadable``), so the
    report still renders.
    """
    found = [ep for ep in importlib.metadata.entry_points(group=SECTION_GROUP) if ep.name == name]
    if not found:
        return {
            "status": "unreadable",
            "path": f"(entry point {SECTION_GROUP}:{name})",
            "error": f"no package registers the {name!r} section (is the policy side installed?)",
            "command": f"pip install the package that provides {name!r}",
        }
    try:
        provider = found[0].load()
        made = provider(inputs) if spec is None else provider(inputs, spec=spec)
        if not isinstance(made, Mapping) or "status" not in made:
            raise TypeError(f"returned {type(made).__name__}, not a section dict with a status")
        return dict(made)
    except Exception as exc:  # a broken provider must not take the report down
        return {
            "status": "unreadable",
            "path": f"(entry point {SECTION_GROUP}:{name} = {found[0].value})",
            "error": f"{type(exc).__name__}: {exc}",
            "command": "fix or reinstall the package that provides it",
        }


def _recorded_specs(inputs: ReportInputs) -> list[tuple[str, dict[str, str]]]:
    """(part, {id, version, sha256}) for every input that names its spec."""
    out = []
    for name in ("proof", "certificate", "mutation", "fuzz", "trials"):
        data = inputs.data(name)
        if data is not None and isinstance(data.get("spec"), dict):
            out.append((inputs.part(name).path, SpecRef.from_json(data["spec"]).to_json()))
    return out


def resolve_spec(spec: str | Spec | None, inputs: ReportInputs) -> tuple[Spec | None, str]:
    """The spec the report describes, and how it was found.

    Args:
        spec: A spec file, a registered id or a loaded spec; None to use the spec the inputs
            name (it must be registered).
        inputs: The inputs.

    Raises:
        SpecError: When ``spec`` is given and cannot be loaded.
    """
    from medvla_safety.runtime.spec import load_spec

    if spec is not None:
        loaded = load_spec(spec)
        if not isinstance(spec, str):
            return loaded, "given"
        # a file is named relative to the project, never by a path of the machine
        return loaded, f"given: {project_path(spec) if Path(spec).exists() else spec}"
    for part, recorded in _recorded_specs(inputs):
        if not recorded["id"]:
            continue
        try:
            loaded = load_spec(recorded["id"])
        except SpecError:
            return None, (
                f"{part} names {recorded['id']}, which is not a registered spec; "
                "pass the spec file with --spec"
            )
        return loaded, f"the registered spec {recorded['id']}, named by {part}"
    return None, "no input names a spec; pass one with --spec"


def _seeds(inputs: ReportInputs) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    proof, cert = inputs.proof(), inputs.data("certificate")
    fuzz, trials = inputs.fuzz(), inputs.trials()
    if proof is not None:
        out.append({"what": "proof (solver seed)", "seed": proof.seed, "note": ""})
    if cert is not None:
        out.append({"what": "certificate (solver seed)", "seed": cert.get("seed"), "note": ""})
    mutation = inputs.mutation()
    if mutation is not None:
        note = "" if mutation.seed is not None else "mutation.json records no seed"
        out.append({"what": "mutation (solver seed)", "seed": mutation.seed, "note": note})
    if fuzz is not None:
        workers = fuzz.workers or 1
        out.append(
            {
                "what": "fuzz campaign",
                "seed": fuzz.seed,
                "note": f"{workers} worker(s): worker k uses seed + k; scenarios seed + 1000 + k",
            }
        )
    if trials is not None:
        out.append(
            {
                "what": "closed-loop trials",
                "seed": trials.protocol.seed,
                "note": "trial i uses seed + i",
            }
        )
    return out


def _strength_row(mut: Mapping[str, Any]) -> dict[str, Any]:
    """The summary's spec-strength row (the mutation score and what it counts)."""
    if mut["status"] == "ok":
        score = mut["score"]
        review = sum(r["review"] for r in mut["survived"])
        design = (mut.get("categories") or {}).get("design")
        if design is not None and isinstance(score, int | float):
            judged = sum(design.get(s, 0) for s in ("killed", "survived", "unknown"))
            text = (
                f"mutation score {score:.0%} of non-equivalent mutants: "
                f"{design.get('killed', 0)} of {judged} design mutants killed"
                + (f" ({review} flagged for review)" if review else "")
                + f", {len(mut.get('equivalent') or [])} proved equivalent (excluded)"
                f", {mut.get('requirement_only') or 0} requirement-only and "
                f"{mut.get('assumption_only') or 0} assumption-only apart"
            )
            ok = not design.get("survived") and not design.get("unknown")
        else:
            text = (
                f"mutation score {score:.0%}: {mut['counts']['killed']} killed, "
                f"{mut['counts']['survived']} survived"
                + (f" ({review} flagged for review)" if review else "")
                + f", {mut['counts']['unknown']} undecided"
                if isinstance(score, int | float)
                else "no score"
            )
            ok = not mut["counts"]["survived"]
        return {"what": "spec strength", "state": "ok" if ok else "warn", "text": text}
    return {"what": "spec strength", "state": "none", "text": "not run"}


def _summary(content: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The headline facts, each with a plain state: ok, bad, warn or none (not run)."""
    rows: list[dict[str, Any]] = []
    proof = content["proof"]
    if proof["status"] == "ok":
        c = proof["counts"]
        rows.append(
            {
                "what": "proof",
                "state": "ok" if proof["verdict"] == "PROVED" else "bad",
                "text": f"{proof['verdict']}: {c['PROVED']} proved, {c['REFUTED']} refuted, "
                f"{c['UNKNOWN']} unknown",
            }
        )
    else:
        rows.append({"what": "proof", "state": "none", "text": "not run"})
    cert = content["certificate"]
    if cert["status"] == "ok":
        rows.append(
            {
                "what": "certificate",
                "state": "ok" if cert["accepted"] else "bad",
                "text": "intact, matches the spec, proves every property"
                if cert["accepted"]
                else "; ".join(cert["problems"]) or f"verdict {cert['verdict']}",
            }
        )
    else:
        rows.append({"what": "certificate", "state": "none", "text": "not run"})
    rows.append(_strength_row(content["mutation"]))
    fz = content["fuzz"]
    if fz["status"] == "ok":
        states, scen = fz["states"] or {}, fz["scenarios"] or {}
        failed = bool(fz["gate_failed"])
        rows.append(
            {
                "what": "fuzzing",
                "state": "bad" if failed else "ok",
                "text": (
                    "the gate FAILED: it accepted an invalid state or executed an unsafe action"
                    if failed
                    else f"the gate held: {states.get('decisions', 0)} fuzzed decisions, "
                    f"{scen.get('episodes', 0)} scenario episodes, "
                    f"{len(states.get('findings') or [])} kinds of forbidden proposal caught"
                ),
            }
        )
    else:
        rows.append({"what": "fuzzing", "state": "none", "text": "not run"})
    tr = content["trials"]
    if tr["status"] == "ok":
        s = tr["summary"]
        rows.append(
            {
                "what": "closed-loop trials",
                "state": "bad" if tr["unsafe"] else "ok",
                "text": f"{s.get('successes', 0)}/{s.get('trials', 0)} succeeded, "
                f"{s.get('unsafe_goal', 0)} unsafe {tr['goal']} executions, "
                f"{s.get('halted', 0)} ended by {tr['halt']}, {s.get('handovers', 0)} handovers",
            }
        )
    else:
        rows.append({"what": "closed-loop trials", "state": "none", "text": "not run"})
    au = content["audit"]
    if au["status"] == "ok":
        rows.append(
            {
                "what": "audit log",
                "state": "ok" if au["ok"] else "bad",
                "text": f"chain intact: {au['records']} records"
                if au["ok"]
                else f"BROKEN at line {au['problem']['line']}: {au['problem']['message']}",
            }
        )
    else:
        rows.append({"what": "audit log", "state": "none", "text": "not run"})
    case = content["assurance"]
    if case["status"] == "ok":
        c = case["counts"]
        rows.append(
            {
                "what": "assurance case",
                "state": "ok" if case["supported"] else "bad" if case["failed"] else "warn",
                "text": f"top goal {case['top']}: {c['supported']} supported, "
                f"{c['unsupported']} unsupported, {c['undeveloped']} undeveloped"
                + (f" (failed: {', '.join(case['failed'])})" if case["failed"] else ""),
            }
        )
    else:
        rows.append({"what": "assurance case", "state": "none", "text": case["reason"]})
    ident = content["identification"]
    mismatched = [r["part"] for r in ident["spec_checks"] if not r["matches"]]
    rows.append(
        {
            "what": "spec identity",
            "state": "bad" if mismatched or content["spec"] is None else "ok",
            "text": (
                "the spec could not be loaded: " + ident["spec_source"]
                if content["spec"] is None
                else f"inputs made for another spec text: {', '.join(mismatched)}"
                if mismatched
                else "every input names this exact spec (sha256)"
            ),
        }
    )
    return rows


def report_content(
    inputs: str | Path | ReportInputs,
    *,
    spec: str | Spec | None = None,
    tests_dir: Path | None = None,
    generated: datetime | None = None,
) -> dict[str, Any]:
    """Everything the report says, as plain values (what the templates render).

    Args:
        inputs: The inputs directory (or what
            :func:`~medvla_safety.outputs.evidence.inputs.read_inputs`
            found in it).
        spec: The spec (file, registered id or loaded); default: the one the inputs name.
        tests_dir: Where to look for tests that mention property ids (default: for a spec
            this project ships, the checkout's ``tests/``; for any other spec, none: the
            library's own tests are no evidence for it).
        generated: The generation time (default: now, UTC).

    Raises:
        ReportError: When the inputs directory does not exist.
        SpecError: When ``spec`` is given and cannot be loaded.

    Example:
        >>> import tempfile
        >>> content = report_content(tempfile.mkdtemp(), spec="electrode-implantation-v1")
        >>> content["proof"]["status"], len(content["spec"]["functions"])
        ('missing', 7)
    """
    found = inputs if isinstance(inputs, ReportInputs) else read_inputs(inputs)
    loaded, source = resolve_spec(spec, found)
    return content_for(found, loaded, source, tests_dir=tests_dir, generated=generated)


def content_for(
    found: ReportInputs,
    loaded: Spec | None,
    source: str,
    *,
    tests_dir: Path | None = None,
    generated: datetime | None = None,
) -> dict[str, Any]:
    """:func:`report_content` for inputs already read and a spec already resolved."""
    import medvla_safety

    sha = loaded.sha256 if loaded is not None else None
    when = (generated or datetime.now(UTC)).astimezone(UTC)
    proof = proof_section(found)
    certificate = certificate_section(found, sha)
    cert_sha = certificate.get("content_sha256") if certificate["status"] == "ok" else None
    spec_checks = [
        {
            "part": part,
            "id": rec["id"],
            "version": rec["version"],
            "sha256": rec["sha256"],
            "matches": sha is not None and rec["sha256"] == sha,
        }
        for part, rec in _recorded_specs(found)
    ]
    audit = audit_section(found, cert_sha, sha)
    if audit["status"] == "ok":
        spec_checks.append(
            {
                "part": found.part("audit").path,
                "id": ", ".join(audit["specs"]) or "—",
                "version": "",
                "sha256": "",
                "matches": audit["spec_matches"] and sha is not None,
            }
        )
    identification = {
        "tool_version": medvla_safety.__version__,
        "code": code_version(),
        "solver": {
            "proof": (found.data("proof") or {}).get("solver"),
            "certificate": (found.data("certificate") or {}).get("solver"),
            "installed": distribution_version("z3-solver"),
        },
        "recorded_tool_versions": {
            part: (found.data(part) or {}).get("tool_version")
            for part in ("proof", "certificate")
            if found.data(part) is not None
        },
        "seeds": _seeds(found),
        "files": found.files,
        "parts": [
            {"name": p.name, "path": p.path, "status": p.status, "error": p.error or ""}
            for p in found.parts.values()
        ],
        "inputs_dir": project_path(found.root),
        "generated": when.isoformat(timespec="seconds"),
        "platform": platform_summary(),
        "spec_source": source,
        "spec_checks": spec_checks,
    }
    tests = evidence_tests_dir(loaded, tests_dir)
    content: dict[str, Any] = {
        "sections": SECTIONS,
        "identification": identification,
        "spec": spec_view(loaded) if loaded is not None else None,
        "proof": proof,
        "certificate": certificate,
        "mutation": mutation_section(found),
        "fuzz": fuzz_section(found),
        "trials": trials_section(found),
        "models": plugin_section("models", found, loaded),
        "traceability": traceability(
            loaded,
            found.data("proof"),
            found.data("certificate"),
            found.data("mutation"),
            found.data("fuzz"),
            tests,
        ),
        "assurance": assurance_section(found, loaded, tests),
        "third_party": third_party(),
        "audit": audit,
    }
    content["summary"] = _summary(content)
    return content
