"""The safety report an auditor of medical-device software reads (HTML and PDF).

It gathers the evidence in an inputs directory (proof, certificate, mutation analysis,
fuzzing, closed-loop trials, audit log; any part may be missing and then says "not run"),
ties it by hashes to the exact spec, code, solver, seeds and data, and renders one set of
jinja2 templates to a self-contained HTML file and, through WeasyPrint, an A4 PDF.

Importing this package loads none of jinja2, matplotlib or WeasyPrint; building a report
needs them (``pip install 'medvla-safety[report]'``).

Example:
    >>> import tempfile
    >>> from medvla_safety.outputs.report import build_report
    >>> files = build_report(tempfile.mkdtemp(), tempfile.mkdtemp(), formats=["html"],
    ...                      spec="electrode-implantation-v1")
    >>> files.html.read_text(encoding="utf-8").count("Not run.") >= 5
    True
"""

from __future__ import annotations

from medvla_safety.outputs.evidence.inputs import ReportError, ReportInputs, read_inputs
from medvla_safety.outputs.report.content import SECTIONS, report_content
from medvla_safety.outputs.report.render import (
    FORMATS,
    ReportFiles,
    build_report,
    render_html,
    write_pdf,
)

__all__ = [
    "FORMATS",
    "SECTIONS",
    "ReportError",
    "ReportFiles",
    "ReportInputs",
    "build_report",
    "read_inputs",
    "render_html",
    "report_content",
    "write_pdf",
]
