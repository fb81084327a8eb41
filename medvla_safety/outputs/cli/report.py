"""``report``: the safety report an auditor reads, from a folder of evidence."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from medvla_safety.outputs.cli.app import ExitCode, app, err, out

__all__ = ["report"]


@app.command()
def report(
    inputs: Annotated[
        Path,
        typer.Option(
            "--inputs",
            help="Folder with proof.json, trials.json, "
            "mutation.json, fuzz/, audit.jsonl (what demo writes).",
        ),
    ] = Path("out"),
    output: Annotated[Path, typer.Option("--out", "-o", help="Where the report goes.")] = Path(
        "out/report"
    ),
    spec: Annotated[
        str | None, typer.Option(help="Spec file or id (default: the one the inputs name).")
    ] = None,
    fmt: Annotated[str, typer.Option("--format", help="html, pdf or html,pdf.")] = "html,pdf",
    tests: Annotated[
        Path | None,
        typer.Option(
            "--tests",
            help="Your tests folder: the tests that name each property are its evidence "
            "(default: the checkout's tests/ for a spec this project ships; none otherwise).",
        ),
    ] = None,
) -> None:
    """Write the safety report (HTML and PDF) an auditor reads, from a folder of evidence.

    Every section is present; a part of the evidence that is missing says so plainly, with
    the command that makes it.
    """
    from medvla_safety.outputs.report.cli import report_command

    if tests is not None and not tests.is_dir():
        err.print(f"--tests {tests} is not a folder (pass the folder of your tests)", markup=False)
        raise typer.Exit(ExitCode.USAGE)
    html, pdf = report_command(inputs, output, spec, (fmt,), tests)
    for path in (html, pdf):
        if path is not None:
            out.print(f"wrote {path}", markup=False)
