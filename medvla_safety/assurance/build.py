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

What a piece of evidence says is decided here; whether it supports its claim (and so every
status) is decided by :class:`~medvla_safety.assurance.model.AssuranceCase`.

No file is taken at its word. ``certificate.json`` is read as the gate reads it (its content
hash, its format, its invariants parsed with the spec language's grammar, its signature when a
key is given) and must name this spec text; then it is **re-checked now** with cvc5
(:func:`~medvla_safety.certify.certify`, a second or two for the shipped spec), and a proof or
re-check leaf is supported only when that re-check discharges every obligation of the
property with nothing trusted. ``proof.json`` and ``certify.json`` must agree with the
verified certificate and with the re-check; the assumption nodes come from the verified
certificate's cores, not from ``proof.json``.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from medvla_safety.assurance.junit import JunitReport, read_junit
from medvla_safety.assurance.model import (
    AssuranceCase,
    AssuranceError,
    Evidence,
    EvidenceKind,
    EvidenceState,
    Node,
)
from medvla_safety.errors import MedVLAError
from medvla_safety.prove.certificate import Certificate
from medvla_safety.prove.results import Verdict, assumptions_of
from medvla_safety.report.evidence import certificate_section
from medvla_safety.report.inputs import PARTS, ReportInputs, read_inputs
from medvla_safety.report.traceability import evidence_tests_dir, traceability
from medvla_safety.spec.compiled import Spec

if TYPE_CHECKING:
    from medvla_safety.certify import CertifyResult

__all__ = ["CLAUSES", "JUNIT", "build_case"]

JUNIT = ("junit.xml", "pytest --junitxml=junit.xml, or pass a report with --junit")
"""Where the test outcomes are looked for in the evidence folder, and what makes them."""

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

_WF = (
    "wf:assumptions-consistent",
    "wf:init-satisfiable",
    "wf:effects-in-domain",
    "wf:steps-complete",
)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-") or "x"


@dataclass(frozen=True)
class _Checked:
    """``certificate.json`` as verified here, and its re-check by cvc5 now.

    Attributes:
        cert: The certificate, when it verifies (intact, readable, for this spec text, signed
            with the key when one is given).
        problem: Why it does not verify (the state and reason a leaf shows), else None.
        recheck: cvc5's answers now (None when the certificate does not verify or cvc5
            cannot run).
        recheck_problem: Why there is no re-check.
    """

    cert: Certificate | None
    problem: tuple[EvidenceState, str] | None
    recheck: CertifyResult | None = None
    recheck_problem: str = ""

    def live_problem(self, pid: str) -> str | None:
        """Why the re-check now does not vouch for ``pid`` (None when it does)."""
        if self.recheck is None:
            return f"certificate.json not re-checked now: {self.recheck_problem}"
        trusted = [u for u in self.recheck.untrusted if u.startswith((f"{pid}/", f"{pid}: "))]
        if trusted:
            return "re-checked now, but trusted, not re-checked: " + "; ".join(trusted)
        mine = [a for a in self.recheck.answers if a.obligation.property_id == pid]
        if not mine:
            return f"re-checked now: certificate.json has no obligation for {pid}"
        bad = [a for a in mine if not a.ok]
        if bad:
            return "re-checked now, cvc5 does not confirm it: " + "; ".join(
                f"{a.obligation.id}: expected {a.obligation.expect}, cvc5 said {a.answer}"
                for a in bad
            )
        return None

    def live_count(self, pid: str) -> int:
        """How many obligations of ``pid`` the re-check now discharged."""
        if self.recheck is None:
            return 0
        return sum(1 for a in self.recheck.answers if a.obligation.property_id == pid and a.ok)


_RECHECKS: dict[tuple[str, str], CertifyResult] = {}
"""Re-checks made in this process, by (spec sha256, certificate content): the same inputs give
the same obligations, so a case built twice from one folder re-checks it once."""


def _rechecked(cert: Certificate, spec: Spec) -> CertifyResult:
    from medvla_safety.certify import certify

    key = (spec.sha256, cert.computed_hash())
    if key not in _RECHECKS:
        if len(_RECHECKS) >= 16:
            _RECHECKS.clear()
        _RECHECKS[key] = certify(cert, spec)
    return _RECHECKS[key]


def _verify(spec: Spec, inputs: ReportInputs, key: bytes | None) -> _Checked:
    """Read ``certificate.json`` as the gate would, and re-check it with cvc5 now."""
    part = inputs.part("certificate")
    if part.status == "missing":
        return _Checked(None, ("missing", f"{part.path} not found: not run"))
    try:
        cert = Certificate.read(inputs.root / part.path, key=key)
    except MedVLAError as exc:
        return _Checked(None, ("failed", f"{part.path} does not verify: {exc}"))
    got, want = cert.spec, spec.ref
    if (got.id, got.version, got.sha256) != (want.id, want.version, want.sha256):
        return _Checked(None, ("stale", f"{part.path} certifies another spec text"))
    try:
        return _Checked(cert, None, _rechecked(cert, spec))
    except MedVLAError as exc:  # a malformed invariant, or no cvc5 here
        return _Checked(cert, ("failed", f"{part.path} does not re-check: {exc}"), None, str(exc))


@dataclass(frozen=True)
class _Found:
    """The evidence folder as read once: parts, traceability rows, certificate, junit."""

    spec: Spec
    inputs: ReportInputs
    rows: Mapping[str, Mapping[str, Any]]
    certificate: Mapping[str, Any]
    junit: JunitReport | None
    junit_problem: str
    junit_source: str
    checked: _Checked

    def source(self, part: str) -> tuple[str, str]:
        """(path relative to the evidence folder, sha256 of the file) of one part."""
        path = self.inputs.part(part).path
        file = self.inputs.file(path)
        return path, file.sha256 if file else ""

    def absent(self, kind: EvidenceKind, part: str) -> Evidence:
        """The evidence of a part that is missing or unreadable."""
        p = self.inputs.part(part)
        return Evidence(
            kind=kind,
            state="missing" if p.status == "missing" else "failed",
            reason=f"{p.path} not found: not run" if p.status == "missing" else str(p.error),
            source=p.path,
            command=p.command,
        )


class _Make:
    """Evidence of one kind from one part of the folder, about the spec the part names."""

    def __init__(self, found: _Found, kind: EvidenceKind, part: str, sha: str) -> None:
        self.kind, self.part, self.sha = kind, part, sha
        self.source, self.sha256 = found.source(part)

    def __call__(self, state: EvidenceState, text: str, **fields: Any) -> Evidence:
        """``ok`` evidence with ``text`` as its summary, or evidence that does not count, why."""
        return Evidence(
            kind=self.kind,
            state=state,
            **{"summary" if state == "ok" else "reason": text},
            **{
                "source": self.source,
                "sha256": self.sha256,
                "spec_sha256": self.sha,
                "command": PARTS[self.part][1],
                **fields,
            },
        )


_DIFFERS = "its verdicts differ from proof.json"


def _certificate_problem(cert: Mapping[str, Any], pid: str) -> tuple[EvidenceState, str] | None:
    """Why ``certificate.json`` does not vouch for ``pid`` (None when it does, or is absent)."""
    if cert["status"] != "ok":
        return None
    if any("different text of the spec" in p for p in cert["problems"]):
        return "stale", "certificate.json certifies another spec text"
    other = [p for p in cert["problems"] if p != _DIFFERS]
    if other:
        return "failed", "certificate.json: " + "; ".join(other)
    differs = [d for d in cert["disagreements"] if d.startswith(f"{pid}:")]
    if differs:
        return "failed", "certificate.json and proof.json disagree: " + "; ".join(differs)
    return None


def _proof(found: _Found, pid: str, kind: EvidenceKind = "proof") -> Evidence:
    proof = found.inputs.proof()
    if proof is None:
        return found.absent(kind, "proof")
    make = _Make(found, kind, "proof", proof.spec.sha256)
    result = next((r for r in proof.results if r.id == pid), None)
    if result is None:
        return make("missing", f"proof.json has no verdict for {pid}")
    if result.verdict is Verdict.REFUTED:
        return make("failed", f"REFUTED: {result.message}")
    if result.verdict is not Verdict.PROVED:
        why = result.reason_unknown or result.message
        return make("unknown", f"UNKNOWN (never taken as proved): {why}")
    cert = found.certificate
    if cert["status"] != "ok":
        return make("missing", "PROVED, but no certificate.json binds the verdict for the gate")
    problem = _certificate_problem(cert, pid)
    if problem is not None:
        return make(*problem)
    checked = found.checked
    if checked.problem is not None or checked.cert is None:
        return make(*(checked.problem or ("failed", "certificate.json does not verify")))
    certified = {c.id: c.verdict for c in checked.cert.properties}
    if certified.get(pid) != "PROVED":
        return make("failed", f"certificate.json does not certify {pid} as PROVED")
    live = checked.live_problem(pid)
    if live is not None:
        return make("failed", live)
    return make(
        "ok",
        f"Z3: {result.message or 'PROVED'}; certificate sha256 "
        f"{checked.cert.content_sha256[:16]}…, re-checked now by cvc5",
        source=f"{make.source}, {found.inputs.part('certificate').path}",
        sha256=checked.cert.content_sha256,
        command=PARTS["certificate"][1],
    )


def _recheck(found: _Found, pid: str) -> Evidence:
    art = found.inputs.certify()
    if art is None:
        return found.absent("recheck", "certify")
    make = _Make(found, "recheck", "certify", art.spec.sha256)
    cert = found.certificate
    if cert["status"] == "ok" and art.certificate_sha256 != cert["content_sha256"]:
        return make("stale", "certify.json re-checked another certificate than certificate.json")
    problem = _certificate_problem(cert, pid)
    if problem is not None:
        return make(*problem)
    trusted = art.untrusted_for(pid)
    if trusted:
        return make("failed", "trusted, not re-checked: " + "; ".join(trusted))
    obligations = art.for_property(pid)
    if not obligations:
        return make("missing", f"certify.json has no obligation for {pid}")
    bad = [o for o in obligations if not o.ok]
    if bad:
        return make(
            "failed", "; ".join(f"{o.id}: expected {o.expect}, cvc5 said {o.answer}" for o in bad)
        )
    checked = found.checked
    if checked.problem is not None or checked.cert is None:
        return make(*(checked.problem or ("failed", "certificate.json does not verify")))
    if art.certificate_sha256 != checked.cert.content_sha256:
        return make("stale", "certify.json re-checked another certificate than certificate.json")
    live = checked.live_problem(pid)
    if live is not None:
        return make("failed", live)
    n, now = len(obligations), checked.live_count(pid)
    if now != n:
        return make(
            "failed", f"certify.json lists {n} obligations of {pid}; a re-check now writes {now}"
        )
    return make(
        "ok", f"{n}/{n} obligations re-checked by {art.solver or 'cvc5'}, and again now: {now}/{n}"
    )


def _tests(found: _Found, pid: str) -> Evidence:
    tests = found.rows[pid]["tests"]
    junit = found.junit

    def make(state: EvidenceState, text: str) -> Evidence:
        return Evidence(
            kind="tests",
            state=state,
            **{"summary" if state == "ok" else "reason": text},
            **{
                "source": found.junit_source,
                "command": JUNIT[1],
                "sha256": junit.sha256 if junit is not None else "",
            },
        )

    if tests is None:
        return make("missing", "no tests folder searched: pass the user's tests (--tests DIR)")
    if not tests:
        return make("missing", f"no test names {pid}")
    if junit is None:
        named = "1 test names it" if len(tests) == 1 else f"{len(tests)} tests name it"
        return make("missing", f"{named}; " + found.junit_problem)
    outcomes = junit.outcomes(tests)
    failed = [t for t, o in outcomes.items() if o == "failed"]
    if failed:
        return make("failed", f"{len(failed)} failed: " + ", ".join(failed))
    open_ = [f"{t} ({o})" for t, o in outcomes.items() if o != "passed"]
    if open_:
        return make("missing", f"{len(open_)} of {len(tests)} did not pass: " + ", ".join(open_))
    names = ", ".join(t.split("::")[-1] for t in tests[:3]) + (", …" if len(tests) > 3 else "")
    return make("ok", f"{len(tests)} passed: {names}")


def _fuzz_coverage(found: _Found, pid: str) -> Evidence:
    fuzz = found.inputs.fuzz()
    if fuzz is None:
        return found.absent("fuzz", "fuzz")
    make = _Make(found, "fuzz", "fuzz", fuzz.spec.sha256)
    if fuzz.gate_failed:
        return make("failed", "the gate failed under fuzzing")
    row = found.rows[pid]
    atoms, uncovered = int(row["atoms"]), list(row["uncovered"])
    if uncovered:
        return make(
            "missing",
            f"{len(uncovered)} of {atoms} guard conditions not seen both "
            "true and false: " + "; ".join(uncovered),
        )
    decisions = fuzz.states.decisions if fuzz.states is not None else 0
    return make(
        "ok", f"{atoms}/{atoms} guard conditions seen both ways ({decisions} fuzzed decisions)"
    )


def _kills(found: _Found, pid: str) -> Evidence:
    mutation = found.inputs.mutation()
    if mutation is None:
        return found.absent("mutants", "mutation")
    make = _Make(found, "mutants", "mutation", mutation.spec.sha256)
    row, total = found.rows[pid], len(mutation.results)
    if row["kills"] is None:  # mutate --first-killer: one killer per mutant was recorded
        return make("missing", "per-property kills not counted (mutate --first-killer)")
    kills, sole = int(row["kills"] or 0), int(row["sole_kills"] or 0)
    if not kills:
        return make("missing", f"kills none of the {total} spec mutants")
    return make("ok", f"kills {kills} of {total} spec mutants ({sole} alone)")


def _strength(found: _Found) -> Evidence:
    m = found.inputs.mutation()
    if m is None:
        return found.absent("strength", "mutation")
    make = _Make(found, "strength", "mutation", m.spec.sha256)
    c = m.counts
    seed = m.seed
    seeded = f", solver seed {seed}" if seed is not None else ", no solver seed recorded"
    design = m.categories.get("design")
    if design is not None:
        # issue 12: the score is over the non-equivalent design mutants; mutants proved
        # equivalent are excluded with their proofs, requirement/assumption ones apart
        text = (
            f"{design.get('killed', 0)} of "
            f"{sum(design.get(s, 0) for s in ('killed', 'survived', 'unknown'))} "
            f"non-equivalent design mutants killed, {m.equivalent or 0} proved equivalent, "
            f"{m.requirement_only or 0} requirement-only and {m.assumption_only or 0} "
            f"assumption-only apart, of {len(m.results)} mutants{seeded}"
        )
        c = design
    else:
        text = (
            f"{c.get('killed', 0)} killed, {c.get('survived', 0)} survived, "
            f"{c.get('unknown', 0)} undecided of {len(m.results)} mutants{seeded}"
        )
    if not c.get("killed", 0):
        return make("missing", "no mutant was judged: " + text)
    if c.get("survived", 0) + c.get("unknown", 0):
        return make("failed", text)
    return make("ok", text)


def _campaign(found: _Found) -> Evidence:
    fuzz = found.inputs.fuzz()
    if fuzz is None:
        return found.absent("campaign", "fuzz")
    make = _Make(found, "campaign", "fuzz", fuzz.spec.sha256)
    decisions = fuzz.states.decisions if fuzz.states is not None else 0
    episodes = fuzz.scenarios.episodes if fuzz.scenarios is not None else 0
    crashes = len(fuzz.scenarios.crashes) if fuzz.scenarios is not None else 0
    text = f"{decisions} fuzzed decisions, {episodes} scenario episodes, seed {fuzz.seed}"
    if fuzz.gate_failed:
        return make(
            "failed", f"the gate accepted an invalid state or executed an unsafe action ({text})"
        )
    if crashes:
        return make("failed", f"{crashes} scenario episodes crashed ({text})")
    if not decisions and not episodes:
        return make("missing", "the campaign made no decision")
    return make("ok", "the gate held: " + text)


def _trials(found: _Found) -> Evidence:
    t = found.inputs.trials()
    if t is None:
        return found.absent("trials", "trials")
    make = _Make(found, "trials", "trials", t.spec.sha256)
    s = t.summary
    text = (
        f"{s.successes}/{s.trials} succeeded, {s.unsafe_goal} unsafe {t.goal} executions, "
        f"{s.unsafe_executions} unsafe executions, {s.halted} ended by {t.halt}, "
        f"seed {t.protocol.seed}"
    )
    if t.unsafe:
        return make("failed", text)
    if not s.trials:
        return make("missing", "no trial was run")
    return make("ok", text)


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


def _read(
    spec: Spec,
    inputs: ReportInputs,
    tests_dir: Path | None,
    junit: Path | None,
    key: bytes | None = None,
) -> _Found:
    trace = traceability(
        spec,
        inputs.data("proof"),
        inputs.data("certificate"),
        inputs.data("mutation"),
        inputs.data("fuzz"),
        tests_dir,
    )
    rows: dict[str, Mapping[str, Any]] = {}
    for h in trace["hazards"]:
        rows.update({p["id"]: p for p in h["properties"]})
    rows.update({p["id"]: p for p in trace["untraced"]})
    path = junit if junit is not None else inputs.root / JUNIT[0]
    report, problem = None, ""
    if junit is not None or path.is_file():
        report = read_junit(path)
    else:
        problem = f"not run: no {JUNIT[0]} in the evidence ({JUNIT[1]})"
    source = JUNIT[0] if junit is None else path.name
    return _Found(
        spec,
        inputs,
        rows,
        certificate_section(inputs, spec.sha256),
        report,
        problem,
        source,
        _verify(spec, inputs, key),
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
        >>> from medvla_safety.spec import load_spec
        >>> case = build_case(load_spec("electrode-implantation-v1"), tempfile.mkdtemp())
        >>> case.status("G-top").value, case.supported
        ('unsupported', False)
    """
    start = time.perf_counter()
    inputs = evidence if isinstance(evidence, ReportInputs) else read_inputs(evidence)
    tests = evidence_tests_dir(spec, tests_dir)
    found = _read(spec, inputs, tests, junit, key)
    out = _Nodes()
    hazards = list(spec.hazards)
    span = f"{hazards[0]}–{hazards[-1]}" if len(hazards) > 1 else "".join(hazards) or "(none)"
    top_context = (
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
    assumption_ids: dict[str, str] = {}

    def assumption(core_id: str) -> str:
        if core_id not in assumption_ids:
            base = "A-" + _slug(core_id.removeprefix("assume:"))
            nid, i = base, 2
            while nid in out.nodes:
                nid, i = f"{base}-{i}", i + 1
            assumption_ids[core_id] = out.add(
                Node(id=nid, type="Assumption", text=_assumption_text(spec, core_id))
            )
        return assumption_ids[core_id]

    # what each proof took on trust, from the verified certificate (never from proof.json)
    cores: dict[str, tuple[str, ...]] = {}
    if found.checked.cert is not None:
        for cp in found.checked.cert.properties:
            core = [*cp.core, *(c for h in cp.parts for c in h.core)]
            cores[cp.id] = tuple(dict.fromkeys(assumptions_of(core)))

    def control(prop_id: str) -> str:
        gid = f"G-{_slug(prop_id)}"
        if gid in out.nodes:
            return gid
        prop = next(p for p in spec.properties if p.id == prop_id)
        requirement = " ".join((prop.requirement or prop.description or prop.id).split())
        checks: list[tuple[str, str, Callable[[], Evidence], str]] = [
            (
                "proof",
                f"Z3 proves {prop_id} for this spec text",
                lambda: _proof(found, prop_id),
                "verification",
            ),
            (
                "recheck",
                f"cvc5 re-checks every obligation of the proof of {prop_id}",
                lambda: _recheck(found, prop_id),
                "verification",
            ),
            (
                "tests",
                f"The tests that name {prop_id} pass",
                lambda: _tests(found, prop_id),
                "tests",
            ),
        ]
        if found.rows[prop_id]["atoms"]:
            checks.append(
                (
                    "fuzz",
                    f"Fuzzing saw every guard condition {prop_id} concerns true and false",
                    lambda: _fuzz_coverage(found, prop_id),
                    "effectiveness",
                )
            )
        checks.append(
            (
                "mutants",
                f"{prop_id} constrains the design: it kills spec mutants",
                lambda: _kills(found, prop_id),
                "effectiveness",
            )
        )
        children = tuple(
            out.claim(f"{gid}-{suffix}", text, make(), CLAUSES[clause])
            for suffix, text, make, clause in checks
        )
        context = tuple(assumption(c) for c in cores.get(prop_id, ()))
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

    strategies = []
    for hid, text in spec.hazards.items():
        controls = tuple(control(p.id) for p in spec.properties if hid in p.hazards)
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
    wf_goals = []
    for wf in _WF:
        gid = f"G-{_slug(wf)}"
        children = (
            out.claim(
                f"{gid}-proof", f"Z3 proves {wf}", _proof(found, wf, "wf"), CLAUSES["verification"]
            ),
            out.claim(
                f"{gid}-recheck",
                f"cvc5 re-checks {wf}",
                _recheck(found, wf),
                CLAUSES["verification"],
            ),
        )
        wf_goals.append(
            out.add(
                Node(
                    id=gid,
                    type="Goal",
                    supported_by=children,
                    text=f"The spec is well-formed: {wf} (no property holds vacuously)",
                )
            )
        )
    strength = out.claim(
        "G-strength",
        "The properties are strong: every spec mutant that changes behaviour is killed",
        _strength(found),
        CLAUSES["effectiveness"],
    )
    strategies.append(
        out.add(
            Node(
                id="S-spec",
                type="Strategy",
                text="Argue that the spec the controls are stated in is well-formed and strong",
                supported_by=(*wf_goals, strength),
            )
        )
    )
    operation = (
        out.claim(
            "G-campaign",
            "The gate held under fuzzing (states and fault scenarios)",
            _campaign(found),
            CLAUSES["effectiveness"],
        ),
        out.claim(
            "G-trials",
            "No unsafe action executed in the closed-loop trials",
            _trials(found),
            CLAUSES["effectiveness"],
        ),
    )
    strategies.append(
        out.add(
            Node(
                id="S-operation",
                type="Strategy",
                text="Argue over the gate in operation: fuzzing and closed-loop trials",
                supported_by=operation,
                clause=CLAUSES["tests"],
            )
        )
    )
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
