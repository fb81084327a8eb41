"""The gsn2x YAML: it round-trips to the structure gsn2x 4.3 expects, and the checker has teeth."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from medvla_safety.assurance import build_case
from medvla_safety.assurance.gsn2x import check_gsn2x, dump_gsn2x, to_gsn2x
from medvla_safety.spec import Spec

PROP = "insert-only-when-truly-aligned"


def nodes(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k != "module"}


@pytest.mark.parametrize("spoil", [None, "certify.json", "junit.xml", "mutation.json"])
def test_the_yaml_is_a_clean_gsn2x_argument(
    spec: Spec, evidence: Path, tests_dir: Path, spoil: str | None
) -> None:
    if spoil:
        (evidence / spoil).unlink()
    case = build_case(spec, evidence, tests_dir=tests_dir)
    text = dump_gsn2x(case)
    doc = yaml.safe_load(text)
    assert check_gsn2x(doc) == []
    assert doc == to_gsn2x(case)  # the text says exactly what the model does
    body = nodes(doc)
    assert all(k[:1] in "GSCAJ" for k in body) and not any(
        k.startswith(("CG", "CSn")) for k in body
    )
    for eid, entry in body.items():
        assert isinstance(entry["text"], str) and entry["text"]
        assert "name" not in entry  # gsn2x would read it as module information
        for key in ("supportedBy", "inContextOf"):
            assert all(r in body for r in entry.get(key, [])), (eid, key)
        assert not (entry.get("undeveloped") and entry.get("supportedBy"))
        if "status" in entry:
            assert isinstance(entry["status"], str) and entry["classes"] == [entry["status"]]
    # every undeveloped claim is marked so; a solution is written only when it supports
    for n in case.nodes:
        status = case.status(n.id).value if n.type in ("Goal", "Strategy", "Solution") else None
        if n.type == "Solution":
            assert (n.id in body) == (status == "supported")
        elif status == "undeveloped":
            assert body[n.id]["undeveloped"] is True
            assert "UNDEVELOPED: " in body[n.id]["text"]
    assert doc["module"]["top_goal"] == case.status(case.root).value


def test_full_evidence_writes_no_undeveloped_element(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    doc = nodes(to_gsn2x(build_case(spec, evidence, tests_dir=tests_dir)))
    assert not [k for k, v in doc.items() if v.get("undeveloped")]
    assert doc[f"G-{PROP}-proof"]["supportedBy"] == [f"Sn-{PROP}-proof"]
    assert "sha256" in doc[f"Sn-{PROP}-proof"]["evidence"]


def test_missing_evidence_is_written_undeveloped_without_its_solution(
    spec: Spec, evidence: Path, tests_dir: Path
) -> None:
    (evidence / "certify.json").unlink()
    doc = nodes(to_gsn2x(build_case(spec, evidence, tests_dir=tests_dir)))
    goal = doc[f"G-{PROP}-recheck"]
    assert goal["undeveloped"] is True and "supportedBy" not in goal
    assert goal["classes"] == ["undeveloped"]
    assert f"Sn-{PROP}-recheck" not in doc
    assert doc[f"G-{PROP}"]["status"] == "unsupported"


def good() -> dict[str, Any]:
    return {
        "G1": {"text": "top", "supportedBy": ["S1"], "inContextOf": ["C1"]},
        "S1": {"text": "s", "supportedBy": ["G2", "G3"]},
        "G2": {"text": "g", "supportedBy": ["Sn1"]},
        "G3": {"text": "g", "undeveloped": True},
        "Sn1": {"text": "e"},
        "C1": {"text": "c"},
    }


@pytest.mark.parametrize(
    ("change", "code"),
    [
        (lambda d: d["G2"].update(supportedBy=["G1"]), "C04"),
        (lambda d: d["G2"].update(supportedBy=["Sn9"]), "C03"),
        (lambda d: d.update(X1={"text": "x"}), "V01"),
        (lambda d: d["G3"].pop("undeveloped"), "V02"),
        (lambda d: d["G3"].update(supportedBy=["Sn1"]), "V03"),
        (lambda d: d["G2"].update(supportedBy=["C1"]), "V04"),
        (lambda d: d["Sn1"].update(inContextOf=["C1"]), "V04"),
        (lambda d: d["S1"].update(supportedBy=["G2", "G2", "G3"]), "V05"),
        (lambda d: d["G2"].update(supportedBy=["G2"]), "V06"),
        (lambda d: d.update(G9={"text": "another top", "undeveloped": True}), "C01"),
        (lambda d: d["G2"].update(supportedBy="Sn1"), "C11"),
        (lambda d: d["G2"].update(name="x"), "module information"),
        (lambda d: d["G2"].update(text=""), "no text"),
    ],
)
def test_the_checker_finds_what_gsn2x_would_refuse(change: Any, code: str) -> None:
    assert check_gsn2x(good()) == []
    doc = good()
    change(doc)
    problems = check_gsn2x(doc)
    assert any(code in p for p in problems), problems


def test_an_unreachable_element_is_found() -> None:
    doc = good()
    doc["G5"] = {"text": "loop", "supportedBy": ["G6"]}
    doc["G6"] = {"text": "loop", "supportedBy": ["G5"]}
    problems = check_gsn2x(doc)
    assert any("C04" in p for p in problems)
    assert any(p.startswith("C08") and "G5" in p and "G6" in p for p in problems)


def test_a_document_gsn2x_would_refuse_is_never_written() -> None:
    from medvla_safety.assurance import AssuranceCase, AssuranceError, Evidence, Node
    from medvla_safety.spec.ref import SpecRef

    ok = Evidence(kind="proof", state="ok", summary="PROVED")
    case = AssuranceCase(
        spec=SpecRef(id="x-v1", version="1", sha256="a" * 64),
        root="G1",
        nodes=(
            Node(id="G1", type="Goal", text="   ", supported_by=("Sn1",)),
            Node(id="Sn1", type="Solution", text="proof", evidence=ok),
        ),
    )
    with pytest.raises(AssuranceError, match="G1: no text"):
        dump_gsn2x(case)
