"""Building the assurance case from the spec and a folder of evidence.

The argument (GSN):

- **top goal** ``G-top``: the spec's hazards are controlled, in the context of the spec's id,
  version and sha256 and of the ISO 14971 / IEC 62304 clauses it answers;
- a **strategy per hazard** ``S-<hazard>``: argue over the risk controls traced to it (the
  traceability matrix: hazard → property);
- a **goal per risk control** ``G-<property>`` (the property's requirement), in the context of
  the assumptions its proof took on trust (``assume:…``, ``env:…``, ``assume:domain:…``);
- under each, one goal per kind of verification, each supported by one **solution** standing
  for the checked evidence: the Z3 verdict bound to the certificate hash, the cvc5 re-check,
  the tests that name the property (with their junit outcome), the fuzz coverage of its guard
  conditions, the spec mutants it kills;
- two more strategies: the spec is well-formed (the built-in checks) and strong (mutation
  analysis), and the gate held in operation (fuzz campaign, closed-loop trials).

The argument is laid out here; what a piece of evidence says is decided by the leaves
(``leaves.py``) over the folder as read once (``found.py``); whether it supports its claim (and
so every status) is decided by :class:`~medvla_safety.outputs.assurance.model.AssuranceCase`.

No file is taken at its word. ``certificate.json`` is read as the gate reads it (its content
hash, its format, its invariants parsed with the spec language's grammar, its signature when a
key is given) and must name this spec text; then it is **re-checked now** with cvc5
(:func:`~medvla_safety.analysis.certify.certify`, a second or two for the shipped spec), and a proof
or
re-check leaf is supported only when that re-check discharges every obligation of the
property with nothing trusted. ``proof.json`` and ``certify.json`` must agree with the
verified certificate and with the re-check; the assumption nodes come from the verified
certificate's cores, not from ``proof.json``.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path

from pydantic import ValidationError

from medvla_safety.analysis.prove.certificate import WELL_FORMEDNESS_CHECKS
from medvla_safety.analysis.prove.results import assumptions_of
from medvla_safety.outputs.assurance.found import JUNIT, Found, read_evidence
from medvla_safety.outputs.assurance.leaves import (
    campaign_leaf,
    fuzz_leaf,
    kills_leaf,
    proof_leaf,
    recheck_leaf,
    strength_leaf,
    tests_leaf,
    trials_leaf,
)
from medvla_safety.outputs.assurance.model import AssuranceCase, AssuranceError, Evidence, Node
from medvla_safety.outputs.evidence.inputs import ReportInputs, read_inputs
from medvla_safety.outputs.evidence.traceability import evidence_tests_dir
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["CLAUSES", "JUNIT", "build_case"]

CLAUSES: Mapping[str, str] = {
    "top": "ISO 14971:2019 §7.6 (completeness of risk control)",
    "hazard": "ISO 14971:2019 §5.4 (hazards, hazardous situations); IEC 62304 §7.1",
    "control": "ISO 14971:2019 §7.1 (risk control measures); IEC 62304 §5.2.3, §7.2.2",
    "verification": "ISO 14971:2019 §7.2 (verification of implementation); IEC 62304 §7.3.1",
    "tests": "IEC 62304 §5.5.5 (unit verification), §5.7 (system testing)",
    "effectiveness": "ISO 14971:2019 §7.2 (verification of effectiveness); IEC 62304 §5.7",
    "traceability": "IEC 62304 §7.3.3 (traceability hazard → control → verification)",
}
"""The clauses each layer of the argument answers to (a guide for the auditor, not a claim of
conformity): hazard → risk control → verification."""

_WF = WELL_FORMEDNESS_CHECKS  # every built-in check a certificate must prove
_WF_MEANS = {
    "wf:reset-keeps-invariants": "the proved properties hold after an operator reset",
    "wf:world-moved-keeps-invariants": "the properties hold after a step in which nothing ran",
}


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-") or "x"


class _Nodes:
    """Collects nodes in order; one goal + solution pair per piece of evidence."""

    def __init__(self) -> None:
        self.nodes: dict[str, Node] = {}

    def add(self, node: Node) -> str:
        if node.id in self.nodes:  # two names (hazards, properties) that make one node id
            raise AssuranceError(
                f"the case is no well-formed argument: two elements would be {node.id}"
            )
        self.nodes[node.id] = node
        return node.id

    def claim(self, gid: str, text: str, evidence: Evidence, clause: str = "") -> str:
        """A goal supported by one solution standing for ``evidence``."""
        sn = "Sn" + gid[1:]
        label = (
            evidence.summary if evidence.state == "ok" else f"{evidence.state}: {evidence.reason}"
        )
        where = f" [{evidence.source}]" if evidence.source else ""
        self.add(Node(id=gid, type="Goal", text=text, supported_by=(sn,), clause=clause))
        self.add(Node(id=sn, type="Solution", text=label + where, evidence=evidence))
        return gid


def _assumption_text(spec: Spec, core_id: str) -> str:
    kind, _, name = core_id.partition(":")
    if kind == "env":
        rule = next((r for r in spec.environment if r.id == name), None)
        if rule is not None:
            return f"Environment rule {name}: {rule.description or rule.text} ({rule.text})"
    elif name.startswith("domain:"):
        var = name.removeprefix("domain:")
        return f"The world keeps the hidden variable {var} within its declared domain"
    else:
        a = next((a for a in spec.assumptions if a.id == name), None)
        if a is not None:
            return f"Assumption {name}: {a.text}"
    return f"Taken on trust by the proof: {core_id}"


def _top_context(out: _Nodes, spec: Spec) -> tuple[str, ...]:
    """The top goal's context: the spec's identity, the standards, what counts as evidence."""
    return (
        out.add(
            Node(
                id="C-spec",
                type="Context",
                text=f"Spec {spec.id} {spec.version}, sha256 {spec.sha256}",
            )
        ),
        out.add(
            Node(
                id="C-standards",
                type="Context",
                text="Risk management after ISO 14971:2019 and IEC 62304 (§7.3.3): "
                "hazard → risk control → verification",
            )
        ),
        out.add(
            Node(
                id="J-evidence",
                type="Justification",
                text="Only checked evidence supports a claim: evidence that is missing, "
                "failed, UNKNOWN or made for another spec text leaves it undeveloped",
            )
        ),
    )


class _Controls:
    """The goal per risk control, with the assumptions its proof took on trust as context."""

    def __init__(self, out: _Nodes, spec: Spec, found: Found) -> None:
        self.out, self.spec, self.found = out, spec, found
        self.assumption_ids: dict[str, str] = {}
        # what each proof took on trust, from the verified certificate (never from proof.json)
        self.cores: dict[str, tuple[str, ...]] = {}
        if found.checked.cert is not None:
            for cp in found.checked.cert.properties:
                core = [*cp.core, *(c for h in cp.parts for c in h.core)]
                self.cores[cp.id] = tuple(dict.fromkeys(assumptions_of(core)))

    def assumption(self, core_id: str) -> str:
        """The assumption node of one thing a proof took on trust (one node per core id)."""
        out = self.out
        if core_id not in self.assumption_ids:
            base = "A-" + _slug(core_id.removeprefix("assume:"))
            nid, i = base, 2
            while nid in out.nodes:
                nid, i = f"{base}-{i}", i + 1
            self.assumption_ids[core_id] = out.add(
                Node(id=nid, type="Assumption", text=_assumption_text(self.spec, core_id))
            )
        return self.assumption_ids[core_id]

    def control(self, prop_id: str) -> str:
        """The goal of the risk control ``prop_id``, with a claim per kind of verification."""
        out, found = self.out, self.found
        gid = f"G-{_slug(prop_id)}"
        if gid in out.nodes:
            return gid
        prop = next(p for p in self.spec.properties if p.id == prop_id)
        requirement = " ".join((prop.requirement or prop.description or prop.id).split())
        children = tuple(
            out.claim(f"{gid}-{suffix}", text, make(), CLAUSES[clause])
            for suffix, text, make, clause in _checks(found, prop_id)
        )
        context = tuple(self.assumption(c) for c in self.cores.get(prop_id, ()))
        return out.add(
            Node(
                id=gid,
                type="Goal",
                text=f"Risk control {prop_id} ({prop.kind}): {requirement}",
                supported_by=children,
                in_context_of=context,
                clause=CLAUSES["control"],
            )
        )


def _checks(found: Found, prop_id: str) -> list[tuple[str, str, Callable[[], Evidence], str]]:
    """(suffix, claim, evidence, clause) of each kind of verification of one risk control."""
    checks: list[tuple[str, str, Callable[[], Evidence], str]] = [
        (
            "proof",
            f"Z3 proves {prop_id} for this spec text",
            lambda: proof_leaf(found, prop_id),
            "verification",
        ),
        (
            "recheck",
            f"cvc5 re-checks every obligation of the proof of {prop_id}",
            lambda: recheck_leaf(found, prop_id),
            "verification",
        ),
        (
            "tests",
            f"The tests that name {prop_id} pass",
            lambda: tests_leaf(found, prop_id),
            "tests",
        ),
    ]
    if found.rows[prop_id]["atoms"]:
        checks.append(
            (
                "fuzz",
                f"Fuzzing saw every guard condition {prop_id} concerns true and false",
                lambda: fuzz_leaf(found, prop_id),
                "effectiveness",
            )
        )
    checks.append(
        (
            "mutants",
            f"{prop_id} constrains the design: it kills spec mutants",
            lambda: kills_leaf(found, prop_id),
            "effectiveness",
        )
    )
    return checks


def _hazard_strategies(out: _Nodes, spec: Spec, risk: _Controls) -> list[str]:
    """A strategy per hazard over its risk controls (one failing closed when there is none)."""
    hazards = list(spec.hazards)
    strategies = []
    for hid, text in spec.hazards.items():
        controls = tuple(risk.control(p.id) for p in spec.properties if hid in p.hazards)
        ctx = out.add(Node(id=f"C-{_slug(hid)}", type="Context", text=f"{hid}: {text}"))
        strategies.append(
            out.add(
                Node(
                    id=f"S-{_slug(hid)}",
                    type="Strategy",
                    text=f"Argue over the risk controls of {hid}"
                    + ("" if controls else ": none is traced to it"),
                    supported_by=controls,
                    in_context_of=(ctx,),
                    clause=CLAUSES["hazard"],
                )
            )
        )
    if not hazards:  # nothing to argue over is not an argument: fail closed
        strategies.append(
            out.add(
                Node(
                    id="S-hazards",
                    type="Strategy",
                    text="Argue over the identified hazards: the spec identifies none",
                    clause=CLAUSES["hazard"],
                )
            )
        )
    return strategies


def _spec_strategy(out: _Nodes, found: Found) -> str:
    """The spec the controls are stated in is well-formed (the built-in checks) and strong."""
    wf_goals = []
    for wf in _WF:
        gid = f"G-{_slug(wf)}"
        children = (
            out.claim(
                f"{gid}-proof",
                f"Z3 proves {wf}",
                proof_leaf(found, wf, "wf"),
                CLAUSES["verification"],
            ),
            out.claim(
                f"{gid}-recheck",
                f"cvc5 re-checks {wf}",
                recheck_leaf(found, wf),
                CLAUSES["verification"],
            ),
        )
        wf_goals.append(
            out.add(
                Node(
                    id=gid,
                    type="Goal",
                    supported_by=children,
                    text=f"The spec is well-formed: {wf} "
                    f"({_WF_MEANS.get(wf, 'no property holds vacuously')})",
                )
            )
        )
    strength = out.claim(
        "G-strength",
        "The properties are strong: every spec mutant that changes behaviour is killed",
        strength_leaf(found),
        CLAUSES["effectiveness"],
    )
    return out.add(
        Node(
            id="S-spec",
            type="Strategy",
            text="Argue that the spec the controls are stated in is well-formed and strong",
            supported_by=(*wf_goals, strength),
        )
    )


def _operation_strategy(out: _Nodes, found: Found) -> str:
    """The gate held in operation: the fuzz campaign and the closed-loop trials."""
    operation = (
        out.claim(
            "G-campaign",
            "The gate held under fuzzing (states and fault scenarios)",
            campaign_leaf(found),
            CLAUSES["effectiveness"],
        ),
        out.claim(
            "G-trials",
            "No unsafe action executed in the closed-loop trials",
            trials_leaf(found),
            CLAUSES["effectiveness"],
        ),
    )
    return out.add(
        Node(
            id="S-operation",
            type="Strategy",
            text="Argue over the gate in operation: fuzzing and closed-loop trials",
            supported_by=operation,
            clause=CLAUSES["tests"],
        )
    )


def build_case(
    spec: Spec,
    evidence: str | Path | ReportInputs,
    *,
    tests_dir: Path | None = None,
    junit: Path | None = None,
    generated: datetime | None = None,
    key: bytes | None = None,
) -> AssuranceCase:
    """The assurance case for ``spec`` from a folder of evidence.

    Args:
        spec: The spec the case argues about (evidence for another sha256 is stale).
        evidence: The evidence folder (what ``demo`` writes: ``proof.json``,
            ``certificate.json``, ``certify.json``, ``mutation.json``, ``fuzz/``,
            ``trials.json``, ``junit.xml``; any may be missing), or what ``read_inputs``
            found in it.
        tests_dir: Where to look for the tests that name each property (default: for a
            spec this project ships, the checkout's ``tests/``; for any other, none: its
            tests goals are undeveloped until the user's tests are given).
        junit: A junit XML report of a test run (default: ``junit.xml`` in the evidence
            folder; without one every tests goal is undeveloped: not run).
        generated: The time to record (default: now).
        key: The user's certificate key (audit key format): ``certificate.json`` must be
            signed with it, or no proof leaf is supported.

    Raises:
        ReportError: When the evidence folder does not exist.
        AssuranceError: When the junit report cannot be read.

    Example:
        >>> import tempfile
        >>> from medvla_safety.runtime.spec import load_spec
        >>> case = build_case(load_spec("electrode-implantation-v1"), tempfile.mkdtemp())
        >>> case.status("G-top").value, case.supported
        ('unsupported', False)
    """
    start = time.perf_counter()
    inputs = evidence if isinstance(evidence, ReportInputs) else read_inputs(evidence)
    tests = evidence_tests_dir(spec, tests_dir)
    found = read_evidence(spec, inputs, tests, junit, key)
    out = _Nodes()
    hazards = list(spec.hazards)
    span = f"{hazards[0]}–{hazards[-1]}" if len(hazards) > 1 else "".join(hazards) or "(none)"
    top_context = _top_context(out, spec)
    strategies = [
        *_hazard_strategies(out, spec, _Controls(out, spec, found)),
        _spec_strategy(out, found),
        _operation_strategy(out, found),
    ]
    out.add(
        Node(
            id="G-top",
            type="Goal",
            text=f"The hazards {span} of {spec.title or spec.id} are controlled",
            supported_by=tuple(strategies),
            in_context_of=top_context,
            clause=CLAUSES["top"],
        )
    )
    nodes = [out.nodes["G-top"], *(n for i, n in out.nodes.items() if i != "G-top")]
    when = (generated or datetime.now(UTC)).astimezone(UTC)
    try:
        return AssuranceCase(
            spec=spec.ref,
            root="G-top",
            nodes=tuple(nodes),
            generated=when.isoformat(timespec="seconds"),
            seconds=time.perf_counter() - start,
        )
    except ValidationError as exc:  # e.g. two hazard ids that make the same node id
        first = exc.errors()[0]
        raise AssuranceError(f"the case is no well-formed argument: {first.get('msg')}") from None
