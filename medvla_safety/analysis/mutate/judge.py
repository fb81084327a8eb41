"""Judging one mutant in a worker process: prove it, or prove it equivalent to the original."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from medvla_safety.analysis.mutate.classify import BEYOND, category_between, change_note, parts_of
from medvla_safety.errors import SpecError
from medvla_safety.runtime.expr.nodes import Expr, Kind

EXISTENTIAL = ("live", "reachable", "recovery")
"""Property kinds that can fail when behaviour is removed (they need some run to exist)."""

_ORIGINALS: dict[str, tuple[Any, list[tuple[str, Expr]], Any, dict[str, str]]] = {}
"""Per worker process: the original spec and its lemmas, by its document's hash (loaded once)."""


def _original(job: Mapping[str, Any]) -> tuple[Any, list[tuple[str, Expr]], Any, dict[str, str]]:
    """The original spec, its lemmas, an equivalence checker and its parts (built once)."""
    from medvla_safety.analysis.prove import SolverOptions
    from medvla_safety.analysis.prove.checks import lemma_of
    from medvla_safety.analysis.prove.equivalence import EquivalenceChecker
    from medvla_safety.runtime.spec import load_spec

    key = job["original_key"]
    if key not in _ORIGINALS:
        spec = load_spec(job["original"])
        proved = set(job["lemmas"])
        lemmas = [
            (p.id, lemma)
            for p in spec.properties
            if p.id in proved and (lemma := lemma_of(spec, p)) is not None
        ]
        options = SolverOptions(**job["options"])
        options = dataclasses.replace(options, timeout_ms=min(options.timeout_ms, 5000))
        _ORIGINALS.clear()
        checker = EquivalenceChecker(spec, lemmas, options)
        _ORIGINALS[key] = (spec, lemmas, checker, parts_of(spec))
    return _ORIGINALS[key]


WORKER_MODULES = (
    "medvla_safety.analysis.mutate.judge",
    "medvla_safety.analysis.prove",
    "medvla_safety.analysis.prove.checks",
    "medvla_safety.analysis.prove.equivalence",
    "medvla_safety.runtime.spec",
)
"""What a worker judging mutants imports: loaded while the parent proves the original."""


def judge_mutant(args: tuple[dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """Judge one mutant in a worker process, with the CPU time it took."""
    import time

    cpu = time.process_time()
    out = _judge_one(args)
    return {**out, "cpu_seconds": time.process_time() - cpu}


def _judge_one(args: tuple[dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """Judge one mutant (runs in a worker process).

    Design and assumption mutants are first checked for equivalence over the rationals: an
    equivalent one cannot be killed and is not proved. The rest are proved, stopping at the
    first refutation; a survivor (or a mutant killed over the rationals only) is then checked
    for equivalence on floats, the states the gate judges.
    """
    import time

    from medvla_safety.analysis.prove import SolverOptions, prove
    from medvla_safety.runtime.spec import load_spec

    doc, job = args
    start = time.perf_counter()
    out: dict[str, Any] = {"killed_by": [], "detail": "", "equivalence": None, "change": ""}
    try:
        mutant = load_spec(doc)
    except SpecError as exc:
        return {**out, "status": "invalid", "detail": str(exc.first), "seconds": 0.0}
    original, lemmas, checker, parts_o = _original(job)
    options = SolverOptions(**job["options"])
    parts_m = parts_of(mutant)
    category = category_between(parts_o, parts_m)
    out["category"] = category
    if category == "identical":
        return {**out, **_IDENTICAL, "seconds": time.perf_counter() - start}
    if _beyond_transitions(parts_o, parts_m):
        fate = _judge_beyond(original, mutant, job, options, parts_o, parts_m)
        return {**out, **fate, "seconds": time.perf_counter() - start}
    # a change to a definition the properties read too changes the requirement as well:
    # the same transition system then does not settle the verdicts, so it is proved
    same_requirement = parts_o["requirement"] == parts_m["requirement"]
    if category != "requirement":
        eq = checker.check(mutant)
        out["equivalence"] = eq.to_json()
        if eq.verdict == "equivalent" and same_requirement:
            return {
                **out,
                "status": "equivalent",
                "change": "equivalent transition system",
                "detail": eq.summary(),
                "seconds": time.perf_counter() - start,
            }
    changed, seeded = _scope(mutant, category, checker, lemmas, parts_o, parts_m, out)
    report = prove(
        mutant,
        options,
        only=changed,
        first_refutation=job.get("killers") == "first",
        until_refuted=job.get("killers") != "first",
        lemmas=seeded,
        float_models=False,  # the verdicts decide a mutant's fate; its traces are not kept
    )
    refuted = [r for r in report.results if r.verdict.value == "REFUTED"]
    unknown = [r.id for r in report.results if r.verdict.value == "UNKNOWN"]
    status = "killed" if refuted else ("unknown" if unknown else "survived")
    if out["equivalence"] is not None and out["equivalence"]["verdict"] == "equivalent":
        if status != "killed":  # the same transition system, and the changed properties hold
            return {
                **out,
                "status": "equivalent",
                "change": "equivalent transition system (its properties changed and hold)",
                "detail": "proved equivalent over the rationals; the changed properties hold",
                "seconds": time.perf_counter() - start,
            }
    elif category != "requirement" and (
        status != "killed" or _witness_off_floats(original, out["equivalence"])
    ):
        # the gate judges floats: equal there, the mutant is no change it could notice (and
        # then a refutation can only be one over the rationals)
        eqf = checker.check(mutant, floats=True)
        if eqf.verdict == "equivalent":
            return {
                **out,
                "status": "equivalent",
                "equivalence": eqf.to_json(),
                "killed_by": [r.id for r in refuted],
                "change": "equivalent on every float state",
                "detail": eqf.summary() + (" (refuted over the rationals only)" if refuted else ""),
                "seconds": time.perf_counter() - start,
            }
        out["equivalence"] = {**(out["equivalence"] or {}), "floats": eqf.to_json()}
    change, note = change_note(
        original, mutant, job["operator"], job["description"], category, status
    )
    detail = note if status == "survived" else ""
    if status == "unknown":
        detail = f"undecided: {', '.join(unknown)}"
    return {
        **out,
        "status": status,
        "killed_by": [r.id for r in refuted],
        "change": change,
        "detail": detail,
        "seconds": time.perf_counter() - start,
    }


_IDENTICAL: dict[str, Any] = {
    "status": "equivalent",
    "equivalence": {
        "verdict": "equivalent",
        "over": "rationals",
        "method": "the same compiled spec (constants and definitions written out)",
        "queries": [],
    },
    "change": "no change to the compiled spec",
    "detail": "proved equivalent: the compiled spec is unchanged",
}
"""The fate of a mutant whose compiled spec is the original's (nothing to prove)."""


def _scope(
    mutant: Any,
    category: str,
    checker: Any,
    lemmas: list[tuple[str, Expr]],
    parts_o: Mapping[str, str],
    parts_m: Mapping[str, str],
    out: dict[str, Any],
) -> tuple[set[str] | None, list[tuple[str, Expr]]]:
    """Which properties a mutant must be proved for (None: all), and the lemmas to seed.

    Records the inclusion check of an assumption mutant in ``out["equivalence"]``.
    """
    changed: set[str] | None = None
    if category == "requirement":
        # the design and the assumptions are the original's: the properties whose text did
        # not change keep the original's PROVED verdicts, so only the changed ones are proved
        changed = {
            p.id
            for p in mutant.properties
            if parts_o.get(f"property:{p.id}") != parts_m[f"property:{p.id}"]
        }
    seeded: list[tuple[str, Expr]] = []
    if category == "assumption":
        # a mutant that only removes behaviour (tighter assumptions, a world that does less)
        # keeps every property about all reachable states or steps — its guards are the
        # original's — so only the existential ones (witnesses, recovery) are proved, from
        # the original's invariants, which hold in every state it reaches
        inc = checker.check(mutant, included=True)
        out["equivalence"] = {**(out["equivalence"] or {}), "included": inc.to_json()}
        if inc.verdict == "equivalent":
            changed = {p.id for p in mutant.properties if p.kind in EXISTENTIAL}
            seeded = lemmas
    return changed, seeded


def _beyond_transitions(parts_o: Mapping[str, str], parts_m: Mapping[str, str]) -> bool:
    """True when a mutant must be judged by :func:`_judge_beyond`, not by equivalence.

    That is when it changes the time base, or the shield beyond its ``continues`` rules'
    conditions, or only the shield: a changed condition that comes with a change to the
    transition system (a definition both read) is judged as that change is, since the
    condition is also the derived ``shield-continues-*`` property's, in the requirement.
    """
    if parts_o["time"] != parts_m["time"] or parts_o["shield_mapping"] != parts_m["shield_mapping"]:
        return True
    return parts_o["shield"] != parts_m["shield"] and all(
        parts_o[p] == parts_m[p] for p in ("core", "assumption")
    )


SHIELD_FILTERS = ("deadband", "event_threshold")
"""The shield's fields that only decide whether a component is a command at all."""

FORWARDED_CHECK = "tests/policy/e2e/test_shield.py::test_the_shield_forwards_only_what_it_judged"
"""The test of the claim a filter-only shield mutant's equivalence rests on."""


def _judge_beyond(
    original: Any,
    mutant: Any,
    job: Mapping[str, Any],
    options: Any,
    parts_o: Mapping[str, str],
    parts_m: Mapping[str, str],
) -> dict[str, Any]:
    """Judge a mutant of the time base or the shield, parts the transition system lacks.

    The equivalence proofs compare transition systems, so they cannot clear such a mutant:
    it is proved in full (the ``during_execution`` properties read the time base, the
    shield's derived ``shield-continues-*`` invariants its ``continues`` rules) and killed
    or surviving as any other. Only one that changes nothing but the shield's deadbands or
    event threshold is *equivalent*, without a proof: the prover reads neither (the compiled
    spec is otherwise the original's), they decide only whether a component is a command at
    all, and the shielded controller forwards only the components the shield judged (the
    rest are zeroed: :data:`FORWARDED_CHECK`), so every command that reaches the plant went
    through the same rules and the same gate.
    """
    from medvla_safety.analysis.prove import prove

    beyond = [part for part in BEYOND if parts_o[part] != parts_m[part]]
    base: dict[str, Any] = {"category": "design", "killed_by": [], "equivalence": None}
    if _filters_only(original, mutant, parts_o, parts_m, beyond):
        proof: dict[str, Any] = {
            "verdict": "equivalent",
            "over": "forwarded commands",
            "method": (
                f"only the shield's {' / '.join(SHIELD_FILTERS)} changed: no property reads "
                "them (the rest of the compiled spec is the original's), and the shielded "
                "controller forwards only the components the shield judged, through the same "
                f"rules and gate ({FORWARDED_CHECK})"
            ),
            "queries": [],
            "check": FORWARDED_CHECK,
        }
        return {
            **base,
            "status": "equivalent",
            "equivalence": proof,
            "change": "shield deadband or event threshold (only judged components are forwarded)",
            "detail": "equivalent: " + proof["method"],
        }
    if "time" in beyond:
        change = "weaker time base (longer window or faster drift)"
        note = (
            "REVIEW: every property still holds with the longer window or faster drift: the "
            "margin absorbs it (state the margin as a property, or accept the slack)"
        )
    elif job["operator"] == "drop-shield-rule":
        change = "dropped shield rule"
        note = (
            "REVIEW: what a command amounts to is outside the proved model: no property reads "
            "the shield's rules but its continues rules' requires, and no shield requirement "
            "(shield.requirements) names a command the dropped rule decided"
        )
    elif job["operator"] == "scale-shield":
        change = "changed shield threshold"
        note = (
            "REVIEW: the shield's heights are outside the proved model: no property reads "
            "them, and no shield requirement (shield.requirements) names a command the change "
            "decides otherwise"
        )
    else:
        change = "changed shield condition"
        note = (
            "REVIEW: no property needs this part of the condition a continuing command is "
            "judged by (shield-continues-* reads the function's action properties)"
        )
    report = prove(
        mutant,
        options,
        first_refutation=job.get("killers") == "first",
        until_refuted=job.get("killers") != "first",
        float_models=False,  # the verdicts decide a mutant's fate; its traces are not kept
    )
    refuted = [r.id for r in report.results if r.verdict.value == "REFUTED"]
    unknown = [r.id for r in report.results if r.verdict.value == "UNKNOWN"]
    if refuted:
        return {**base, "status": "killed", "killed_by": refuted, "change": change, "detail": ""}
    if unknown:
        return {
            **base,
            "status": "unknown",
            "change": change,
            "detail": f"undecided: {', '.join(unknown)}",
        }
    return {**base, "status": "survived", "change": change, "detail": note}


def _filters_only(
    original: Any,
    mutant: Any,
    parts_o: Mapping[str, str],
    parts_m: Mapping[str, str],
    beyond: list[str],
) -> bool:
    """True when the mutant changes nothing but the shield's :data:`SHIELD_FILTERS`."""
    if beyond != ["shield"] or original.shield is None or mutant.shield is None:
        return False
    if any(parts_o[p] != parts_m[p] for p in ("core", "assumption", "requirement")):
        return False
    kept = {f: getattr(original.shield, f) for f in SHIELD_FILTERS}
    return bool(dataclasses.replace(mutant.shield, **kept) == original.shield)


def _witness_off_floats(spec: Any, proof: Mapping[str, Any] | None) -> bool:
    """True when the state where the mutant differs has a gate-visible real no float equals.

    Then the difference may exist over the rationals only, so the mutant is checked on
    floats too (a refutation at such a point — a boundary no float lies on — is no change the
    gate could notice). A witness of floats is a float state where the two differ.
    """
    witness = (proof or {}).get("witness") or {}
    reals = [
        n for n, v in spec.variables.items() if v.kind != "hidden" and v.type.kind is Kind.REAL
    ]
    for state in witness.values():
        if isinstance(state, Mapping) and any(isinstance(state.get(n), str) for n in reals):
            return True
    return False
