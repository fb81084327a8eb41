"""The PDF's tables are readable: no header is drawn outside its cell, none is broken mid-word.

The report is laid out by WeasyPrint (as the PDF is printed) and every table header cell's
lines are read back from the layout boxes: each line must end inside the cell's content box,
and each line break must fall between words (or after a hyphen), never inside a word.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.outputs.report.content import report_content
from medvla_safety.outputs.report.render import render_html
from medvla_safety.runtime.spec import load_spec
from tests.report.test_report_models import eval_doc, trials_doc, write

pytest.importorskip("weasyprint")

SPEC = load_spec("electrode-implantation-v1")
SLACK_PX = 0.5  # rounding of the layout, not an overflow


def _walk(box: Any) -> Iterator[Any]:
    yield box
    for child in getattr(box, "children", ()):
        yield from _walk(child)


def _lines(cell: Any) -> list[tuple[str, float]]:
    """Each line of a cell: its text and its right edge."""
    from weasyprint.formatting_structure.boxes import LineBox, TextBox

    out = []
    for line in (b for b in _walk(cell) if isinstance(b, LineBox)):
        texts = [t for t in _walk(line) if isinstance(t, TextBox) and t.text.strip()]
        if texts:
            right = max(t.position_x + t.width for t in texts)
            out.append(("".join(t.text for t in texts), right))
    return out


def _broken_mid_word(text: str, lines: list[str]) -> str | None:
    """The first line break inside a word of ``text``, as ``"obser / vation"``; else None.

    A break is between words when the cell's text has a space there, or follows a hyphen.
    """
    full = " ".join(text.split())
    at = 0
    for before, after in itertools.pairwise(lines):
        line = " ".join(before.split())
        at = full.find(line, at)
        if at < 0:
            return None  # not the cell's own text (generated content): nothing to judge
        at += len(line)
        if at < len(full) and full[at] != " " and line and line[-1].isalnum():
            return f"{line} / {' '.join(after.split())}"
    return None


def header_problems(html: str) -> list[str]:
    """Every table header of the laid-out document that overflows its cell or is cut mid-word."""
    import weasyprint
    from weasyprint.formatting_structure.boxes import TableBox, TableCellBox

    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    document = weasyprint.HTML(string=html).render()
    problems = []
    for number, page in enumerate(document.pages, start=1):
        for table in (b for b in _walk(page._page_box) if isinstance(b, TableBox)):
            element = getattr(table, "element", None)
            tid = element.get("id") if element is not None else None
            for cell in (b for b in _walk(table) if isinstance(b, TableCellBox)):
                if cell.element_tag != "th":
                    continue
                lines = _lines(cell)
                edge = cell.content_box_x() + cell.width
                text = " ".join(t for t, _ in lines)
                where = f"page {number}, table {tid or '?'}, header {text!r}"
                for line, right in lines:
                    if right > edge + SLACK_PX:
                        problems.append(f"{where}: {line!r} ends {right - edge:.1f}px outside")
                cut = _broken_mid_word("".join(cell.element.itertext()), [t for t, _ in lines])
                if cut is not None:
                    problems.append(f"{where}: broken mid-word ({cut})")
    return problems


def wide_inputs(root: Path) -> Path:
    """The demo's section 7 at its widest: several evaluations and every closed-loop kind."""
    for relative, backbone, cot, obs in (
        ("eval-test.json", "qwen2.5-vl", True, "full"),
        ("models/q25-vision/eval-test.json", "qwen2.5-vl", True, "vision"),
        ("models/q25-nocot/eval-test.json", "qwen2.5-vl", False, "full"),
        ("models/internvl/eval-test.json", "internvl", True, "full"),
        ("models/idefics3/eval-test.json", "idefics3", True, "vision"),
    ):
        doc = eval_doc(backbone, cot=cot, observation=obs)
        per = {f: {"accuracy": 0.9, "support": 5} for f in SPEC.functions}
        doc["metrics"]["per_function"] = per
        write(root, relative, doc)
    write(root, "trials.json", trials_doc("scripted", {}, success_by_budget={"3": 0.7, "6": 1}))
    for name, shielded in (("pi0", False), ("pi0-shielded", True), ("openvla", False)):
        protocol = {"control": "low-level", "shielded": shielded}
        doc = trials_doc(name.split("-")[0], protocol, unsafe_goal=3, handovers=40)
        write(root, f"baselines/trials-{name}.json", doc)
    return root


def test_the_wide_tables_headers_fit_their_cells(tmp_path: Path) -> None:
    html = render_html(report_content(wide_inputs(tmp_path), spec=SPEC.id), SPEC)
    assert 'id="models-offline"' in html and 'id="models-closed-loop"' in html
    assert header_problems(html) == []


def test_the_check_finds_a_header_wider_than_its_cell() -> None:
    # the check itself has teeth: a narrow column with a long header word, and a header that
    # the old styles broke mid-word
    html = (
        "<style>th { font-size: 12pt; }</style><table style='table-layout: fixed; width: 200px'>"
        "<colgroup><col style='width: 20%'><col style='width: 80%'></colgroup>"
        "<thead><tr><th style='white-space: nowrap'>success within six rounds</th>"
        "<th>fine</th></tr></thead></table>"
        "<table style='table-layout: fixed; width: 120px'><colgroup><col style='width: 30%'>"
        "<col style='width: 70%'></colgroup><thead><tr>"
        "<th style='overflow-wrap: break-word'>observation</th><th>x</th></tr></thead></table>"
    )
    problems = header_problems(html)
    assert any("'success within six rounds'" in p and "outside" in p for p in problems), problems
    assert any("broken mid-word" in p for p in problems), problems


def test_the_whole_reports_headers_fit_their_cells(html: str) -> None:
    assert header_problems(html) == []
