"""The gsn2x YAML: it round-trips to the structure gsn2x 4.3 expects, and the checker has teeth."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from medvla_safety.outputs.assurance import build_case
from medvla_safety.outputs.assurance.gsn2x import (
    RENDER_OPTIONS,
    check_gsn2x,
    check_gsn2x_text,
    dump_gsn2x,
    to_gsn2x,
)
from medvla_safety.runtime.spec import Spec

PROP = "insert-only-when-truly-aligned"

GSN2X = shutil.which("gsn2x")
needs_gsn2x = pytest.mark.skipif(
    GSN2X is None,
    reason="the real gsn2x is not on PATH (cargo install gsn2x --version 4.3.2 --locked); "
    "check_gsn2x re-implements its checks",
)


def run_gsn2x(path: Path) -> subprocess.CompletedProcess[str]:
    """``gsn2x -c -l status -l evidence FILE``: its checks only, no figure written."""
    assert GSN2X is not None
    version = subprocess.run([GSN2X, "--version"], capture_output=True, text=True, timeout=30)
    if "4.3.2" not in version.stdout:
        pytest.skip(f"gsn2x on PATH is {version.stdout.strip()!r}, not 4.3.2")
    return subprocess.run(
        [GSN2X, "-c", *RENDER_OPTIONS, str(path)], capture_output=True, text=True, timeout=60
    )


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


# planted errors gsn2x 4.3.2 itself reports, with its code
PLANTED: list[tuple[Any, str]] = [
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
]


@pytest.mark.parametrize(
    ("change", "code"),
    [
        *PLANTED,
        (lambda d: d["G2"].update(supportedBy="Sn1,Sn2"), "C11"),
        (lambda d: d["G2"].update(supportedBy=[1]), "Failed to parse"),
        (lambda d: d["G3"].update(undeveloped="yes"), "Failed to parse"),
        (lambda d: d["G3"].update(classes="red"), "Failed to parse"),
        (lambda d: d["G3"].update(rankIncrement=-1), "Failed to parse"),
        (lambda d: d.update(G4="just text"), "Failed to parse"),
        (lambda d: d.update(module={"brief": "no name"}), "module information"),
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


def test_one_id_is_read_as_a_list_of_one_as_gsn2x_does() -> None:
    doc = good()
    doc["G2"]["supportedBy"] = "Sn1"
    assert check_gsn2x(doc) == []


def text_of(doc: dict[str, Any]) -> str:
    return yaml.safe_dump(doc, sort_keys=False)


@pytest.mark.parametrize(
    ("text", "found"),
    [
        ("G1:\n  text: a\n  undeveloped: true\nG1:\n  text: b\n", "duplicate key"),
        (
            "G1:\n  text: a\n  supportedBy: [G2]\nG2:\n   text: b\n   undeveloped: true\n",
            "uniform indentation",
        ),
        ("- G1\n", "not a mapping"),
        ("G1: {text: [unclosed\n", "Failed to parse YAML"),
    ],
)
def test_the_text_is_read_as_gsn2x_reads_it(text: str, found: str) -> None:
    """gsn2x's reader (serde-saphyr) refuses duplicate keys and non-uniform indentation."""
    assert any(found in p for p in check_gsn2x_text(text, layers=())), check_gsn2x_text(text)


def test_the_layers_it_is_rendered_with_are_used_and_not_reserved() -> None:
    doc = good()
    assert check_gsn2x_text(text_of(doc), layers=()) == []
    unused = check_gsn2x_text(text_of(doc))
    assert any("Layer status is not used" in p for p in unused)
    doc["G2"]["status"] = doc["G2"]["evidence"] = "ok"
    assert check_gsn2x_text(text_of(doc)) == []
    assert any("reserved" in p for p in check_gsn2x_text(text_of(doc), layers=("classes",)))
    assert RENDER_OPTIONS == ("-l", "status", "-l", "evidence")


def test_the_written_text_has_no_anchors(spec: Spec, evidence: Path, tests_dir: Path) -> None:
    text = dump_gsn2x(build_case(spec, evidence, tests_dir=tests_dir))
    assert check_gsn2x_text(text) == []
    assert "&id" not in text and "*id" not in text


def test_an_unreachable_element_is_found() -> None:
    doc = good()
    doc["G5"] = {"text": "loop", "supportedBy": ["G6"]}
    doc["G6"] = {"text": "loop", "supportedBy": ["G5"]}
    problems = check_gsn2x(doc)
    assert any("C04" in p for p in problems)
    assert any(p.startswith("C08") and "G5" in p and "G6" in p for p in problems)


def test_a_document_gsn2x_would_refuse_is_never_written() -> None:
    from medvla_safety.outputs.assurance import AssuranceCase, AssuranceError, Evidence, Node
    from medvla_safety.runtime.spec.ref import SpecRef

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


@needs_gsn2x
@pytest.mark.parametrize("spoil", [None, "junit.xml"])
def test_the_real_gsn2x_accepts_the_case(
    spec: Spec, evidence: Path, tests_dir: Path, tmp_path: Path, spoil: str | None
) -> None:
    if spoil:
        (evidence / spoil).unlink()
    path = tmp_path / "assurance.gsn.yaml"
    path.write_text(dump_gsn2x(build_case(spec, evidence, tests_dir=tests_dir)), "utf-8")
    done = run_gsn2x(path)
    assert done.returncode == 0, done.stderr
    assert "Error" not in done.stderr and "Warning" not in done.stderr, done.stderr


@needs_gsn2x
@pytest.mark.parametrize(("change", "code"), PLANTED)
def test_the_real_gsn2x_reports_what_the_checker_reports(
    tmp_path: Path, change: Any, code: str
) -> None:
    """The re-implemented checks and gsn2x 4.3.2 agree on each planted error."""
    doc = good()
    change(doc)
    assert any(code in p for p in check_gsn2x(doc))
    path = tmp_path / "planted.gsn.yaml"
    path.write_text(text_of(doc), "utf-8")
    assert f"({code})" in run_gsn2x(path).stderr
