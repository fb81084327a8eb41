"""The body of ``medvla-safety report --inputs DIR --out DIR [--spec SPEC] [--format html,pdf]``.

The command line mounts :func:`report_command`; it is a plain function so that the CLI module
imports nothing of the report's optional dependencies.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["report_command"]


def report_command(
    inputs: Path,
    out: Path,
    spec: str | None,
    formats: tuple[str, ...],
    tests: Path | None = None,
) -> tuple[Path | None, Path | None]:
    """Build the safety report; return the HTML and PDF paths (None for a format not asked).

    Args:
        inputs: The inputs directory.
        out: The output directory (created if missing).
        spec: A spec file or registered id; None for the spec the inputs name.
        formats: ``("html", "pdf")``, ``("html,pdf",)``, ``("pdf",)``, ...
        tests: The user's tests folder, searched for tests that name each property (None:
            the checkout's ``tests/`` for a spec this project ships, else none).

    Raises:
        ReportError: No inputs directory, no tests folder at ``tests``, or an unknown format.
        SpecError: ``spec`` cannot be loaded.
        MissingDependencyError: The ``report`` extra is not installed.

    Example:
        >>> import tempfile
        >>> html, pdf = report_command(Path(tempfile.mkdtemp()), Path(tempfile.mkdtemp()),
        ...                            "electrode-implantation-v1", ("html",))
        >>> html.name, pdf
        ('report.html', None)
    """
    from medvla_safety.outputs.evidence.inputs import ReportError
    from medvla_safety.outputs.report.render import build_report

    if tests is not None and not tests.is_dir():
        raise ReportError(f"--tests {tests} is not a folder (pass the folder of your tests)")
    files = build_report(inputs, out, spec=spec, formats=formats, tests_dir=tests)
    return files.html, files.pdf
