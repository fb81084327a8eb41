"""The case built from evidence: complete evidence supports it; each spoilt piece shows red."""

from __future__ import annotations

from pathlib import Path

import pytest

from medvla_safety.outputs.assurance import AssuranceError, Status, build_case
from medvla_safety.runtime.spec import Spec
from tests.assurance.conftest import junit_xml, read, write

PROP = "insert-only-when-truly-aligned"


def restamp(path: Path) -> None:
    """Make an evidence file name another spec text."""
    doc = read(path)
    doc["spec"]["sha256"] = "f" * 64
    write(path, doc)


def test_full_evidence_supports_the_top_goal(spec: Spec, evidence: Path, tests_dir: Path) -> None:
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.supported, [(n.id, case.why(n.id)) for n in case.gaps()]
    assert case.counts()["undeveloped"] == case.counts()["unsupported"] == 0
    # a strategy per hazard, a goal per risk control traced to it, evidence under each
    root = case.by_id[case.root]
    assert [s for s in root.supported_by if s.startswith("S-H")] == [f"S-{h}" for h in spec.hazards]
    for h in spec.hazards:
        traced = [f"G-{p.id}" for p in spec.properties if h in p.hazards]
        assert list(case.by_id[f"S-{h}"].supported_by) == traced
    kinds = [c.id.removeprefix(f"G-{PROP}-") for c in case.children(f"G-{PROP}")]
    assert kinds == ["proof", "recheck", "tests", "fuzz", "mutants"]
    proof = case.by_id[f"Sn-{PROP}-proof"].evidence
    assert proof is not None
    assert proof.sha256 == read(evidence / "certificate.json")["content_sha256"]
    assert "certificate sha256" in case.by_id[f"Sn-{PROP}-proof"].text
    # the proof's assumptions are GSN assumptions in the control's context
    context = case.by_id[f"G-{PROP}"].in_context_of
    assert context and all(case.by_id[a].type == "Assumption" for a in context)
    assert any("perception" in a for a in context)
    assert case.by_id["C-spec"].text.endswith(spec.sha256)


def test_every_check_a_certificate_must_prove_is_a_supported_goal(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    from medvla_safety.analysis.prove.certificate import WELL_FORMEDNESS_CHECKS

    case = build_case(spec, evidence, tests_dir=tests_dir)
    for wf in WELL_FORMEDNESS_CHECKS:
        gid = "G-" + wf.replace(":", "-")
        assert gid in case.by_id, f"the case argues nothing for {wf}"
        kinds = [c.id.removeprefix(f"{gid}-") for c in case.children(gid)]
        assert kinds == ["proof", "recheck"], (wf, kinds)
        assert case.by_id[f"Sn-{gid.removeprefix('G-')}-proof"].evidence is not None, wf


def test_no_evidence_at_all_leaves_everything_undeveloped(spec: Spec, tmp_path: Path) -> None:
    case = build_case(spec, tmp_path, tests_dir=tmp_path)
    assert not case.supported
    assert case.counts()["supported"] == 0
    assert case.why(f"G-{PROP}-proof") == "missing: proof.json not found: not run"


def test_missing_evidence_is_an_undeveloped_goal(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    (evidence / "certify.json").unlink()
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.status(f"G-{PROP}-recheck") is Status.UNDEVELOPED
    assert case.status(f"G-{PROP}-proof") is Status.SUPPORTED
    assert case.status(f"G-{PROP}") is Status.UNSUPPORTED
    assert case.status("S-H1") is Status.UNSUPPORTED
    assert not case.supported


@pytest.mark.parametrize(("verdict", "state"), [("REFUTED", "failed"), ("UNKNOWN", "unknown")])
def test_a_proof_that_is_not_proved_never_supports(
    spec: Spec, evidence: Path, tests_dir: Path, verdict: str, state: str
) -> None:
    proof = read(evidence / "proof.json")
    for r in proof["results"]:
        if r["id"] == PROP:
            r["verdict"] = verdict
    write(evidence / "proof.json", proof)
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.status(f"G-{PROP}-proof") is Status.UNDEVELOPED
    assert case.why(f"G-{PROP}-proof").startswith(f"{state}: {verdict}")
    for h in ("S-H1", "S-H2", "S-H3"):  # the control is shared by three hazards
        assert case.status(h) is Status.UNSUPPORTED
    assert case.status("S-H4") is Status.SUPPORTED
    assert not case.supported


def test_evidence_for_another_spec_text_is_stale(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    restamp(evidence / "trials.json")
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.status("G-trials") is Status.UNDEVELOPED
    assert case.why("G-trials").startswith("stale")
    assert not case.supported


def test_a_certificate_for_another_spec_text_makes_every_proof_stale(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    restamp(evidence / "certificate.json")
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.why(f"G-{PROP}-proof").startswith("stale")
    # and the re-check was of another certificate than this one
    assert case.status(f"G-{PROP}-recheck") is Status.UNDEVELOPED


def test_a_failed_cvc5_obligation_leaves_the_recheck_undeveloped(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    doc = read(evidence / "certify.json")
    for o in doc["obligations"]:
        if o["property_id"] == PROP:
            o["answer"] = "sat"
    write(evidence / "certify.json", doc)
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.why(f"G-{PROP}-recheck").startswith("failed")


def test_tests_not_run_failed_or_absent(spec: Spec, evidence: Path, tests_dir: Path) -> None:
    (evidence / "junit.xml").unlink()
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert "not run" in case.why(f"G-{PROP}-tests")
    named = [f"tests/test_props.py::test_{i}" for i in range(len(spec.properties))]
    failing = "tests/test_props.py::test_0"  # the test that names the first property
    (evidence / "junit.xml").write_text(junit_xml(named, failed={failing}))
    case = build_case(spec, evidence, tests_dir=tests_dir)
    first = spec.properties[0].id
    assert case.why(f"G-{first}-tests").startswith("failed: 1 failed")
    assert case.status(f"G-{spec.properties[1].id}-tests") is Status.SUPPORTED
    (tests_dir / "empty").mkdir(exist_ok=True)
    case = build_case(spec, evidence, tests_dir=tests_dir / "empty")
    assert case.why(f"G-{PROP}-tests") == f"missing: no test names {PROP}"


def test_an_unreadable_junit_report_is_an_error(spec: Spec, evidence: Path) -> None:
    (evidence / "junit.xml").write_text("<html>not junit</html>")
    with pytest.raises(AssuranceError, match="not a junit report"):
        build_case(spec, evidence)
    (evidence / "junit.xml").write_text("<testsuites")
    with pytest.raises(AssuranceError, match="cannot read"):
        build_case(spec, evidence)


def test_fuzz_gaps_and_mutation_survivors_show(spec: Spec, evidence: Path, tests_dir: Path) -> None:
    fuzz = read(evidence / "fuzz" / "fuzz.json")
    fuzz["coverage"]["atoms"][0]["seen_false"] = False
    write(evidence / "fuzz" / "fuzz.json", fuzz)
    mutation = read(evidence / "mutation.json")
    mutation["results"].append({"id": "m-x", "operator": "flip", "status": "survived"})
    mutation["results"] = [r for r in mutation["results"] if PROP not in r.get("killed_by", [])]
    write(evidence / "mutation.json", mutation)
    case = build_case(spec, evidence, tests_dir=tests_dir)
    atom = fuzz["coverage"]["atoms"][0]["condition"]
    fuzzed = [n.id for n in case.gaps() if n.id.endswith("-fuzz") and n.type == "Goal"]
    assert fuzzed and all(atom in case.why(g) for g in fuzzed)
    assert case.why(f"G-{PROP}-mutants").startswith("missing: kills none")
    assert case.why("G-strength").startswith("failed: ")
    assert "solver seed 11" in case.why("G-strength")


def test_an_unsafe_trial_or_a_failed_gate_is_failed_evidence(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    trials = read(evidence / "trials.json")
    trials["summary"]["unsafe_insertions"] = 1
    write(evidence / "trials.json", trials)
    fuzz = read(evidence / "fuzz" / "fuzz.json")
    fuzz["scenarios"]["unsafe_executed"] = [{"cycle": 1, "function": "INSERT"}]
    write(evidence / "fuzz" / "fuzz.json", fuzz)
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.why("G-trials").startswith("failed")
    assert case.why("G-campaign").startswith("failed")
    assert case.why(f"G-{PROP}-fuzz").startswith("failed")


def test_a_hazard_without_a_risk_control_is_an_undeveloped_strategy(
    spec_doc: dict[str, object], evidence: Path, tests_dir: Path
) -> None:
    from medvla_safety.runtime.spec import load_spec

    hazards = spec_doc["hazards"]
    assert isinstance(hazards, dict)
    hazards["H8"] = "A hazard nothing controls."
    case = build_case(load_spec(spec_doc), evidence, tests_dir=tests_dir)
    assert case.status("S-H8") is Status.UNDEVELOPED
    assert "none is traced" in case.by_id["S-H8"].text
    assert case.by_id["G-top"].text.startswith("The hazards H1–H8")


def test_a_spec_that_names_no_hazard_is_no_supported_case(
    spec_doc: dict[str, object], tmp_path: Path
) -> None:
    from medvla_safety.runtime.spec import load_spec

    spec_doc.pop("hazards")
    case = build_case(load_spec(spec_doc), tmp_path, tests_dir=tmp_path)
    assert case.status("S-hazards") is Status.UNDEVELOPED
    assert "(none)" in case.by_id["G-top"].text and not case.supported


def test_hazard_ids_that_make_one_node_id_are_an_error(
    spec_doc: dict[str, object], tmp_path: Path
) -> None:
    from medvla_safety.runtime.spec import load_spec

    hazards = spec_doc["hazards"]
    assert isinstance(hazards, dict)
    hazards["H 1"] = "the same node id as H-1"
    hazards["H-1"] = "a second"
    with pytest.raises(AssuranceError, match="no well-formed argument"):
        build_case(load_spec(spec_doc), tmp_path, tests_dir=tmp_path)


# ---- issue 12a: the mutation score over non-equivalent design mutants -------------------


def test_strength_is_argued_over_the_non_equivalent_design_mutants(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    mutation = read(evidence / "mutation.json")
    for r in mutation["results"]:
        r["category"] = "design"
    mutation["results"] += [
        {"id": "m-eq", "operator": "drop-effect", "status": "equivalent", "category": "design"},
        {
            "id": "m-req",
            "operator": "shift-constant",
            "status": "survived",
            "category": "requirement",
        },
        {"id": "m-env", "operator": "drop-rule", "status": "survived", "category": "assumption"},
    ]
    killed = sum(r["status"] == "killed" for r in mutation["results"])
    mutation.update(
        categories={
            "design": {"killed": killed, "survived": 0, "unknown": 0, "equivalent": 1},
            "requirement": {"survived": 1},
            "assumption": {"survived": 1},
        },
        equivalent=1,
        requirement_only=1,
        assumption_only=1,
    )
    write(evidence / "mutation.json", mutation)
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert case.status("G-strength") is Status.SUPPORTED, case.why("G-strength")
    (strength,) = [
        n.evidence for n in case.by_id.values() if n.evidence and n.evidence.kind == "strength"
    ]
    assert f"{killed} of {killed} non-equivalent design mutants killed" in strength.summary
    assert "1 proved equivalent" in strength.summary and "solver seed 11" in strength.summary
    # a run that kept only each mutant's first killer does not count kills per property
    mutation["killers"] = "first"
    write(evidence / "mutation.json", mutation)
    case = build_case(spec, evidence, tests_dir=tests_dir)
    assert "not counted" in case.why(f"G-{PROP}-mutants")
