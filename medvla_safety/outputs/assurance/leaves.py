"""The leaves of the assurance case: what each piece of evidence says, and whether it counts.

One function per kind of evidence (the Z3 proof, the cvc5 re-check, the tests, fuzz coverage,
mutants killed, spec strength, the fuzz campaign, the closed-loop trials), each reading
:class:`~medvla_safety.outputs.assurance.found.Found` and returning an
:class:`~medvla_safety.outputs.assurance.model.Evidence`. Whether it supports its claim is decided
by
:class:`~medvla_safety.outputs.assurance.model.AssuranceCase`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from medvla_safety.analysis.prove.results import Verdict
from medvla_safety.outputs.assurance.found import JUNIT, Found, Make
from medvla_safety.outputs.assurance.model import Evidence, EvidenceKind, EvidenceState
from medvla_safety.outputs.evidence.inputs import PARTS

__all__ = [
    "campaign_leaf",
    "fuzz_leaf",
    "kills_leaf",
    "proof_leaf",
    "recheck_leaf",
    "strength_leaf",
    "tests_leaf",
    "trials_leaf",
]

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


def proof_leaf(found: Found, pid: str, kind: EvidenceKind = "proof") -> Evidence:
    """The Z3 verdict of ``pid`` (a property or a well-formedness check) and its certificate."""
    proof = found.inputs.proof()
    if proof is None:
        return found.absent(kind, "proof")
    make = Make(found, kind, "proof", proof.spec.sha256)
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


def recheck_leaf(found: Found, pid: str) -> Evidence:
    """cvc5's re-check of every obligation of ``pid``: certify.json, and again now."""
    art = found.inputs.certify()
    if art is None:
        return found.absent("recheck", "certify")
    make = Make(found, "recheck", "certify", art.spec.sha256)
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


def tests_leaf(found: Found, pid: str) -> Evidence:
    """The tests that name ``pid``, and their outcome in the junit report."""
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


def fuzz_leaf(found: Found, pid: str) -> Evidence:
    """The fuzz coverage of the guard conditions ``pid`` concerns (each seen true and false)."""
    fuzz = found.inputs.fuzz()
    if fuzz is None:
        return found.absent("fuzz", "fuzz")
    make = Make(found, "fuzz", "fuzz", fuzz.spec.sha256)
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


def kills_leaf(found: Found, pid: str) -> Evidence:
    """The spec mutants ``pid`` kills."""
    mutation = found.inputs.mutation()
    if mutation is None:
        return found.absent("mutants", "mutation")
    make = Make(found, "mutants", "mutation", mutation.spec.sha256)
    row, total = found.rows[pid], len(mutation.results)
    if row["kills"] is None:  # mutate --first-killer: one killer per mutant was recorded
        return make("missing", "per-property kills not counted (mutate --first-killer)")
    kills, sole = int(row["kills"] or 0), int(row["sole_kills"] or 0)
    if not kills:
        return make("missing", f"kills none of the {total} spec mutants")
    return make("ok", f"kills {kills} of {total} spec mutants ({sole} alone)")


def strength_leaf(found: Found) -> Evidence:
    """The mutation analysis: the design mutants that change behaviour are all killed."""
    m = found.inputs.mutation()
    if m is None:
        return found.absent("strength", "mutation")
    make = Make(found, "strength", "mutation", m.spec.sha256)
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


def campaign_leaf(found: Found) -> Evidence:
    """The fuzz campaign: the gate accepted no invalid state and executed nothing unsafe."""
    fuzz = found.inputs.fuzz()
    if fuzz is None:
        return found.absent("campaign", "fuzz")
    make = Make(found, "campaign", "fuzz", fuzz.spec.sha256)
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


def trials_leaf(found: Found) -> Evidence:
    """The closed-loop trials: no unsafe action executed (judged on ground truth)."""
    t = found.inputs.trials()
    if t is None:
        return found.absent("trials", "trials")
    make = Make(found, "trials", "trials", t.spec.sha256)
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
