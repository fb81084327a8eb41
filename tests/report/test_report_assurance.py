"""The report's assurance-case section: the figure in HTML and PDF, red for what is missing."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import pytest

from medvla_safety.outputs.report import build_report, report_content
from tests.assurance import conftest

# the complete evidence folder of tests/assurance (fixtures shared, not copied)
_proved, evidence, tests_dir = conftest._proved, conftest.evidence, conftest.tests_dir


def figures(html: str) -> list[str]:
    return [
        base64.b64decode(m).decode()
        for m in re.findall(r'src="data:image/svg\+xml;base64,([^"]+)" alt="GSN', html)
    ]


def test_the_html_report_carries_the_case_and_its_figures(
    evidence: Path, tests_dir: Path, tmp_path: Path
) -> None:
    files = build_report(evidence, tmp_path / "out", formats=["html"], tests_dir=tests_dir)
    assert files.html is not None
    html = files.html.read_text(encoding="utf-8")
    assert 'id="assurance"' in html and 'id="assurance-figure"' in html
    svgs = figures(html)
    section = files.content["assurance"]
    assert len(svgs) == 1 + len(section["strategies"])
    assert 'id="G-top"' in svgs[0] and not re.search(r'class="[^"]*undeveloped', svgs[0])
    assert section["supported"] is True
    summary = {r["what"]: r for r in files.content["summary"]}
    assert summary["assurance case"]["state"] == "ok"


def test_missing_evidence_is_red_in_the_report(
    evidence: Path, tests_dir: Path, tmp_path: Path
) -> None:
    (evidence / "mutation.json").unlink()
    content = report_content(evidence, tests_dir=tests_dir)
    section = content["assurance"]
    assert section["supported"] is False
    assert "G-strength" in [g["id"] for g in section["gaps"]]
    summary = {r["what"]: r for r in content["summary"]}
    assert summary["assurance case"]["state"] == "warn"  # missing, not failed
    (evidence / "trials.json").write_text(
        (evidence / "trials.json")
        .read_text()
        .replace('"unsafe_insertions": 0', '"unsafe_insertions": 2')
    )
    failed = report_content(evidence, tests_dir=tests_dir)
    assert {r["what"]: r for r in failed["summary"]}["assurance case"]["state"] == "bad"
    assert failed["assurance"]["failed"] == ["trials"]
    files = build_report(evidence, tmp_path / "out", formats=["html"], tests_dir=tests_dir)
    assert files.html is not None
    html = files.html.read_text(encoding="utf-8")
    assert 'id="assurance-gaps"' in html
    spec_figure = next(s for s in figures(html) if 'id="S-spec"' in s)
    assert re.search(r'<g id="G-strength" class="gsn-goal undeveloped">', spec_figure)


@pytest.mark.slow
def test_the_pdf_report_carries_the_figure(evidence: Path, tests_dir: Path, tmp_path: Path) -> None:
    import pypdfium2

    files = build_report(evidence, tmp_path / "out", formats=["pdf"], tests_dir=tests_dir)
    assert files.pdf is not None
    pdf = pypdfium2.PdfDocument(str(files.pdf))
    text = "\n".join(pdf[i].get_textpage().get_text_range() for i in range(len(pdf)))
    assert "Assurance case (GSN)" in text
    assert "G-top" in text and "S-operation" in text  # text of the SVG figure itself


def test_the_traceability_section_prints_no_absolute_path(evidence: Path, tests_dir: Path) -> None:
    content = report_content(evidence, tests_dir=tests_dir)
    shown = content["traceability"]["tests_dir"]
    assert not Path(shown).is_absolute() and "/tmp" not in shown
    assert not Path(content["identification"]["inputs_dir"]).is_absolute()
    default = report_content(evidence)["traceability"]["tests_dir"]
    assert default == "tests"


def test_the_html_report_prints_no_absolute_path_of_the_machine(
    evidence: Path, tests_dir: Path, tmp_path: Path
) -> None:
    """Issue 12: where the matrix searched for tests (in the checkout or in a folder outside
    it) and where the evidence lay are printed relative to the project, never absolute."""
    from tests.conftest import ROOT

    for where in (tests_dir, None):  # a folder outside the project, then the checkout's tests/
        files = build_report(evidence, tmp_path / "out", formats=["html"], tests_dir=where)
        assert files.html is not None
        html = files.html.read_text(encoding="utf-8")
        section = html[html.index('id="traceability"') :]
        assert "tests" in section
        for machine in (str(ROOT), str(tmp_path), str(evidence), str(Path.home())):
            assert machine not in html, machine
    given = report_content(evidence, spec=str(ROOT / "specs" / "electrode_implantation.yaml"))
    assert given["identification"]["spec_source"] == "given: specs/electrode_implantation.yaml"
    assert given["spec"]["file"] == "specs/electrode_implantation.yaml"
