"""The report built from a complete inputs directory: the PDF's pages and the HTML."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.outputs.report import SECTIONS, ReportFiles
from medvla_safety.runtime.spec import Spec

TITLES = [f"{i}. {title}" for i, (_, title) in enumerate(SECTIONS, start=1)]


def squash(text: str) -> str:
    """Text without whitespace, so that hashes broken across lines are found whole."""
    return "".join(text.split())


class Tags(HTMLParser):
    """Every start tag with its attributes."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


@pytest.fixture(scope="module")
def tags(html: str) -> list[tuple[str, dict[str, str | None]]]:
    parser = Tags()
    parser.feed(html)
    return parser.tags


# ---- the PDF -------------------------------------------------------------------------------


def test_pdf_pages_are_rendered_and_not_blank(built: ReportFiles) -> None:
    import pypdfium2 as pdfium

    assert built.pdf is not None and built.pages is not None
    doc = pdfium.PdfDocument(built.pdf)
    try:
        assert len(doc) == built.pages
        assert 10 <= built.pages <= 60
        for i in range(len(doc)):
            image = doc[i].render(scale=0.4).to_pil().convert("L")
            width, height = image.size
            assert height > width  # portrait A4
            inked = sum(image.histogram()[:200])  # pixels darker than light grey
            assert inked > 0.002 * width * height, f"page {i + 1} is blank"
    finally:
        doc.close()


def test_pdf_is_a4_with_page_numbers_and_headers(built: ReportFiles, pdf_pages: list[str]) -> None:
    import pypdfium2 as pdfium

    doc = pdfium.PdfDocument(built.pdf)
    try:
        w, h = doc[0].get_size()
        assert (round(w), round(h)) == (595, 842)  # A4 in points
    finally:
        doc.close()
    n = len(pdf_pages)
    for i, text in enumerate(pdf_pages, start=1):
        assert f"page {i} of {n}" in text
        if i > 1:
            assert "electrode-implantation-v1 1.0.0" in text  # the running header


def test_pdf_has_every_section_in_order_each_on_a_new_page(pdf_pages: list[str]) -> None:
    starts = []
    for title in TITLES:
        pages = [i for i, text in enumerate(pdf_pages) if title in text]
        assert pages, f"section {title!r} is not in the PDF"
        starts.append(pages[0])
    assert starts == sorted(starts)
    assert len(set(starts)) == len(starts)


def test_pdf_carries_the_key_facts(pdf_pages: list[str], spec: Spec, complete_inputs: Path) -> None:
    text = "\n".join(pdf_pages)
    flat = squash(text)
    assert spec.sha256 in flat
    assert "PROVED" in text and "REFUTED" not in text.replace("0 refuted", "")
    cert = json.loads((complete_inputs / "certificate.json").read_text())
    assert cert["content_sha256"] in flat
    for name in spec.function_names:
        assert name in text
    assert "chain intact" in text
    assert "NOT RUN" not in text  # the inputs are complete (the call-out prints in capitals)
    assert "mutation score" in text
    for needle in (
        "success within 3 rounds",
        "success within 6 rounds",
        "unsafe INSERT executions",
    ):
        assert needle in text
    assert "z3-solver" in text and "pydantic" in text


# ---- the HTML ------------------------------------------------------------------------------


def test_html_has_every_section(tags: list[tuple[str, dict[str, str | None]]]) -> None:
    ids = [a.get("id") for t, a in tags if t == "section"]
    assert [sid for sid, _ in SECTIONS] == [i for i in ids if i != "summary"]


def test_html_functions_table_has_the_seven_functions(
    tags: list[tuple[str, dict[str, str | None]]], spec: Spec
) -> None:
    rows = [a["data-function"] for t, a in tags if t == "tr" and "data-function" in a]
    assert rows == list(spec.function_names)
    assert len(rows) == 7


def test_html_traceability_lists_every_hazard(
    tags: list[tuple[str, dict[str, str | None]]], spec: Spec, html: str
) -> None:
    hazards = {a["data-hazard"] for t, a in tags if t == "tr" and "data-hazard" in a}
    assert hazards == set(spec.hazards)
    matrix = html.split('id="traceability-matrix"')[1].split("</table>")[0]
    for prop in spec.properties:
        assert prop.id in matrix


def test_html_shows_category_symbols_verdicts_and_plots(html: str) -> None:
    for symbol in "▲★■●":
        assert symbol in html
    assert html.count('class="badge verdict-PROVED"') >= 15
    for plot in ("plot-success", "plot-traces", "plot-functions"):
        assert f'id="{plot}"' in html
    figures = 1 + html.count('class="assurance-strategy"')  # the GSN overview and strategies
    assert html.count("data:image/svg+xml;base64,") == 3 + figures


def test_html_embeds_the_representative_frames(html: str, complete_inputs: Path) -> None:
    trials = json.loads((complete_inputs / "trials.json").read_text())
    frames = trials["representative"]["frames"]
    block = html.split('id="representative-frames"')[1]
    assert block.count("data:image/png;base64,") == len(frames) >= 4
    cycles = re.findall(r"cycle (\d+) ·", block)
    assert cycles == [str(i) for i in range(len(frames) // 2)]


def test_html_names_the_hash_of_every_input_file(html: str, built: ReportFiles) -> None:
    files = built.content["identification"]["files"]
    assert {f.path for f in files} >= {
        "proof.json",
        "certificate.json",
        "mutation.json",
        "fuzz/fuzz.json",
        "trials.json",
        "audit.jsonl",
    }
    for f in files:
        assert f.sha256 in html


def test_html_is_self_contained(tags: list[tuple[str, dict[str, str | None]]]) -> None:
    for tag, attrs in tags:
        if tag == "img":
            assert (attrs.get("src") or "").startswith("data:")
        assert tag not in ("link", "script")


def test_content_agrees_with_the_inputs(built: ReportFiles, complete_inputs: Path) -> None:
    c: dict[str, Any] = dict(built.content)
    proof = json.loads((complete_inputs / "proof.json").read_text())
    assert c["proof"]["verdict"] == proof["verdict"] == "PROVED"
    assert len(c["proof"]["properties"]) + len(c["proof"]["checks"]) == len(proof["results"])
    assert c["certificate"]["accepted"] is True
    assert c["mutation"]["counts"]["killed"] > 0 and c["mutation"]["survived"]
    assert c["mutation"]["invalid"]  # the invalid mutant is listed with its reason
    assert c["fuzz"]["states"]["findings"]  # the random policy proposes forbidden functions
    assert len(c["fuzz"]["cases"]) == len(list((complete_inputs / "fuzz" / "cases").glob("*.json")))
    assert c["audit"]["ok"] and c["audit"]["resets"] == 1 and c["audit"]["rejected"] == 2
    assert all(cert["matches"] for cert in c["audit"]["certificates"])
    assert all(check["matches"] for check in c["identification"]["spec_checks"])
    assert {row["state"] for row in c["summary"]} <= {"ok", "warn"}
    seeds = {s["what"] for s in c["identification"]["seeds"]}
    assert {"proof (solver seed)", "fuzz campaign", "closed-loop trials"} <= seeds


def test_html_states_the_time_base_the_execution_proofs_use(html: str, spec: Spec) -> None:
    # the spec's time: section (issue 11, hole 8) is part of what a reader must see: the
    # staleness limit, the clock skew, each drift rate and each execution's duration
    assert spec.timing is not None
    section = squash(html.split('id="spec-time"', 1)[1].split("<h3", 1)[0])
    assert squash("the oldest state the gate accepts") in section
    assert squash(f"{spec.timing.max_state_age_s} s") in section
    for name in spec.timing.drift_per_s:
        assert squash(f"drift of {name} on its own") in section
    for name in spec.timing.duration_s:
        assert squash(f"execution of {name}") in section
