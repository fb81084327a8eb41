"""Rendering the report: one set of jinja2 templates, to HTML and (through WeasyPrint) PDF.

The HTML is self-contained (styles, plots and frames inline), so one file can be archived
with the evidence; the PDF is printed from the very same HTML with the print styles (A4,
running headers, page numbers).
"""

from __future__ import annotations

import importlib.resources
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

from medvla_safety.errors import MissingDependencyError
from medvla_safety.outputs.evidence.inputs import ReportError, read_inputs
from medvla_safety.outputs.evidence.readers import cell
from medvla_safety.outputs.report.content import content_for, resolve_spec
from medvla_safety.outputs.report.paper import is_paper_task
from medvla_safety.runtime.spec.compiled import Spec

if TYPE_CHECKING:
    import jinja2

    from medvla_safety.outputs.report.plots import Trace

__all__ = ["FORMATS", "ReportFiles", "build_report", "parse_formats", "render_html", "write_pdf"]

FORMATS = ("html", "pdf")


@dataclass(frozen=True)
class ReportFiles:
    """What :func:`build_report` wrote.

    Attributes:
        html: The HTML report, when asked for.
        pdf: The PDF report, when asked for.
        pages: The PDF's page count.
        content: What the report says (from :func:`~medvla_safety.outputs.report.report_content`).
    """

    html: Path | None
    pdf: Path | None
    pages: int | None
    content: Mapping[str, Any]


def parse_formats(formats: Iterable[str]) -> tuple[str, ...]:
    """Formats from ``("html", "pdf")`` or ``("html,pdf",)``, checked, without repeats.

    Example:
        >>> parse_formats(["pdf,html", "pdf"])
        ('pdf', 'html')
    """
    out: list[str] = []
    for item in formats:
        for name in item.split(","):
            name = name.strip().lower()
            if not name:
                continue
            if name not in FORMATS:
                raise ReportError(f"unknown report format {name!r}; use html, pdf or html,pdf")
            if name not in out:
                out.append(name)
    if not out:
        raise ReportError("no report format given; use html, pdf or html,pdf")
    return tuple(out)


def _percent(value: object, digits: int = 0) -> str:
    if not isinstance(value, int | float) or isinstance(value, bool):
        return "—"
    return f"{100 * value:.{digits}f}%"


def _number(value: object, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _short(value: object, n: int = 12) -> str:
    text = "" if value is None else str(value)
    return text[:n] + "…" if len(text) > n else text


def _environment() -> jinja2.Environment:
    try:
        import jinja2
    except ImportError:
        raise MissingDependencyError("the safety report", "report", "jinja2") from None
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("medvla_safety.outputs.report", "templates"),
        autoescape=jinja2.select_autoescape(("html", "html.j2", "j2")),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["pct"] = _percent
    env.filters["num"] = _number
    env.filters["short"] = _short
    env.filters["cell"] = cell
    return env


def _stylesheet() -> str:
    return (
        importlib.resources.files("medvla_safety.outputs.report")
        .joinpath("templates", "report.css")
        .read_text(encoding="utf-8")
    )


def _traces(spec: Spec | None, pairs: Mapping[str, str]) -> list[Trace]:
    """The traces plot's panels: each measured/true pair the run traced, in its unit.

    On the paper's task the panels also draw the alignment window its goal requires of the
    measured error and the clearance the true error must stay within (from its constants).
    """
    from medvla_safety.outputs.report.plots import Trace

    units = {n: v.unit for n, v in spec.variables.items()} if spec is not None else {}
    lines: dict[str, list[tuple[str, float, str, str]]] = {}
    if spec is not None and is_paper_task(spec.id):
        c = {n: k.value for n, k in spec.constants.items() if not isinstance(k.value, bool)}
        tip = Fraction(c.get("tip_diameter_um", 0))
        for axis in ("x", "y"):
            measured = f"err_{axis}_um"
            if f"align_window_{axis}_um" in c:
                window = float(c[f"align_window_{axis}_um"])
                lines.setdefault(measured, []).append(("alignment window", window, "#2a7d2a", ":"))
            if f"hole_width_{axis}_um" in c:
                clearance = float((Fraction(c[f"hole_width_{axis}_um"]) - tip) / 2)
                lines.setdefault(measured, []).append(
                    ("hole clearance", clearance, "#b22222", "-.")
                )
    return [
        Trace(m, t, units.get(m) or units.get(t), tuple(lines.get(m, ()))) for m, t in pairs.items()
    ]


def render_html(content: Mapping[str, Any], spec: Spec | None = None) -> str:
    """The report as one self-contained HTML document.

    Args:
        content: What :func:`~medvla_safety.outputs.report.report_content` returned (the trials
            plots
            are drawn here, into ``content["trials"]["plots"]``).
        spec: The spec, for the categories' symbols and the variables' units in the plots.
    """
    env = _environment()
    trials = content["trials"]
    if trials["status"] == "ok" and not trials["plots"]:
        from medvla_safety.outputs.report.plots import trial_plots
        from medvla_safety.runtime.spec.report import CATEGORY_SYMBOLS

        symbols = {}
        if spec is not None:
            symbols = {n: CATEGORY_SYMBOLS.get(a.category, "") for n, a in spec.functions.items()}
        trials["plots"] = trial_plots(trials, symbols, _traces(spec, trials["pairs"]))
    template = env.get_template("report.html.j2")
    return template.render(content, stylesheet=_stylesheet())


def write_pdf(html: str, path: Path, base_url: Path | None = None) -> int:
    """Print ``html`` to a PDF file with WeasyPrint; return its page count."""
    import logging
    import warnings

    with warnings.catch_warnings():
        # WeasyPrint >= 66 warns at import when the system lacks libharfbuzz-subset (it then
        # subsets fonts with fontTools): a note for the machine's administrator, not an error
        warnings.filterwarnings(
            "ignore", message="HarfBuzz-Subset will be required", category=DeprecationWarning
        )
        try:
            import weasyprint
        except ImportError:
            raise MissingDependencyError("the PDF report", "report", "weasyprint") from None
    # WeasyPrint logs every CSS property it does not know at WARNING; they are not errors
    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    document = weasyprint.HTML(
        string=html, base_url=str(base_url) if base_url is not None else None
    ).render()
    document.write_pdf(str(path))
    return len(document.pages)


def build_report(
    inputs: str | Path,
    out: str | Path,
    *,
    spec: str | Spec | None = None,
    formats: Iterable[str] = FORMATS,
    tests_dir: Path | None = None,
    generated: datetime | None = None,
    name: str = "report",
) -> ReportFiles:
    """Build the safety report from an inputs directory.

    Args:
        inputs: The inputs directory (``proof.json``, ``certificate.json``, ``mutation.json``,
            ``fuzz/``, ``audit.jsonl``, ``trials.json``; any may be missing).
        out: Where to write ``report.html`` and/or ``report.pdf`` (created if missing).
        spec: The spec (file, registered id or loaded); default: the one the inputs name.
        formats: ``html``, ``pdf`` or both (``("html,pdf",)`` is accepted too).
        tests_dir: Where to look for tests that mention property ids (default: for a spec
            this project ships, the checkout's ``tests/``; else none is searched).
        generated: The generation time printed in the report (default: now).
        name: The files' base name.

    Returns:
        The files written, the PDF's page count, and the report's content.

    Raises:
        ReportError: No inputs directory, or an unknown format.
        SpecError: ``spec`` is given and cannot be loaded.
        MissingDependencyError: jinja2, matplotlib or weasyprint is not installed
            (``pip install 'medvla-safety[report]'``).

    Example:
        >>> import tempfile
        >>> files = build_report(tempfile.mkdtemp(), tempfile.mkdtemp(), formats=["html"],
        ...                      spec="electrode-implantation-v1")
        >>> files.html.name, files.pdf
        ('report.html', None)
    """
    wanted = parse_formats(formats)
    found = read_inputs(inputs, exclude=[out])  # an output folder inside the inputs is no input
    loaded, source = resolve_spec(spec, found)
    content = content_for(found, loaded, source, tests_dir=tests_dir, generated=generated)
    html = render_html(content, loaded)
    target = Path(out)
    target.mkdir(parents=True, exist_ok=True)
    html_path = pdf_path = None
    pages = None
    if "html" in wanted:
        html_path = target / f"{name}.html"
        html_path.write_text(html, encoding="utf-8")
    if "pdf" in wanted:
        pdf_path = target / f"{name}.pdf"
        pages = write_pdf(html, pdf_path, Path(inputs))
    return ReportFiles(html_path, pdf_path, pages, content)
