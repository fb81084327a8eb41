"""``mutate``: measure the spec's strength by proving its mutants."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from medvla_safety.cli.app import (
    ExecutorOpt,
    ExitCode,
    FormatOpt,
    SpecArg,
    app,
    check_format,
    err,
    load_or_exit,
    make_executor_or_exit,
    out,
    write_json,
)

__all__ = ["mutate", "print_mutation"]


@app.command()
def mutate(
    spec: SpecArg,
    fmt: FormatOpt = "table",
    jobs: Annotated[int | None, typer.Option(help="Worker processes (default: all cores).")] = None,
    executor: ExecutorOpt = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address.")] = None,
    output: Annotated[Path | None, typer.Option("--out", "-o", help="Write JSON here.")] = None,
    min_score: Annotated[
        float | None, typer.Option(help="Exit 1 when the mutation score is below this.")
    ] = None,
) -> None:
    """Measure the spec's strength: prove mutants of SPEC and report the mutation score.

    A mutant is killed when a property is refuted for it; survivors are changes the
    properties would not catch, listed for review.
    """
    check_format(fmt)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from medvla_safety.mutate import run_mutation

    loaded = load_or_exit(spec)
    doc = loaded.model.model_dump(mode="json", exclude_none=True)
    ex = make_executor_or_exit(executor, jobs, address)
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=fmt == "json",
    ) as bar:
        task = bar.add_task("proving mutants", total=None)
        report = run_mutation(
            doc,
            executor=ex,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )
    data = report.to_json()
    if output is not None:
        write_json(output, data)
    if fmt == "json":
        out.print_json(json.dumps(data))
    else:
        print_mutation(report)
    if min_score is not None and report.score < min_score:
        raise typer.Exit(ExitCode.FAILED)


def print_mutation(report: Any) -> None:
    """Print the mutation score, the score by operator and the surviving mutants."""
    counts = report.to_json()["counts"]
    out.print(
        f"[bold]{report.spec.id} {report.spec.version}[/]: mutation score "
        f"{report.score:.0%} — {counts['killed']} killed, {counts['survived']} survived, "
        f"{counts['unknown']} undecided, {counts['invalid']} invalid, "
        f"in {report.seconds:.1f} s"
    )
    by_op: dict[str, list[int]] = {}
    for r in report.results:
        k = by_op.setdefault(r.operator, [0, 0])
        k[0] += r.status == "killed"
        k[1] += r.status in ("killed", "survived", "unknown")
    t = Table(title="by operator")
    for col in ("operator", "killed", "judged"):
        t.add_column(col)
    for op, (killed, judged) in by_op.items():
        t.add_row(op, str(killed), str(judged))
    out.print(t)
    rest = [r for r in report.results if r.status in ("survived", "unknown")]
    if rest:
        s = Table(title="surviving and undecided mutants (changes the properties do not catch)")
        for col in ("status", "mutant", "change"):
            s.add_column(col, overflow="fold")
        for r in rest:
            s.add_row(r.status, r.id, r.description + (f" ({r.detail})" if r.detail else ""))
        out.print(s)
