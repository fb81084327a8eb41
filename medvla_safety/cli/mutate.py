"""``mutate``: measure the spec's strength by proving its mutants."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from medvla_safety.cli.app import (
    ExecutorOpt,
    ExitCode,
    FormatOpt,
    SpecArg,
    app,
    check_format,
    load_or_exit,
    make_executor_or_exit,
    out,
    progress_bar,
    write_json,
)

if TYPE_CHECKING:
    from medvla_safety.mutate import MutationArtefact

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

    from medvla_safety.mutate import run_mutation

    loaded = load_or_exit(spec)
    doc = loaded.model.model_dump(mode="json", exclude_none=True)
    ex = make_executor_or_exit(executor, jobs, address)
    with progress_bar(disable=fmt == "json") as bar:
        task = bar.add_task("proving mutants", total=None)
        report = run_mutation(
            doc,
            executor=ex,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )
    artefact = report.artefact()
    data = artefact.model_dump(mode="json")
    if output is not None:
        write_json(output, data)
    if fmt == "json":
        out.print_json(json.dumps(data))
    else:
        print_mutation(artefact)
    if min_score is not None and report.score < min_score:
        raise typer.Exit(ExitCode.FAILED)


def print_mutation(mutation: MutationArtefact) -> None:
    """Print the mutation score, the score by operator and the surviving mutants."""
    counts = mutation.counts
    score = "no" if mutation.score is None else f"{mutation.score:.0%}"
    out.print(
        f"[bold]{mutation.spec.id} {mutation.spec.version}[/]: mutation score "
        f"{score} — {counts.get('killed', 0)} killed, {counts.get('survived', 0)} survived, "
        f"{counts.get('unknown', 0)} undecided, {counts.get('invalid', 0)} invalid, "
        f"in {mutation.seconds:.1f} s"
    )
    t = Table(title="by operator")
    for col in ("operator", "killed", "judged"):
        t.add_column(col)
    for op, row in mutation.by_operator().items():
        t.add_row(op, str(row["killed"]), str(row["killed"] + row["survived"] + row["unknown"]))
    out.print(t)
    rest = mutation.with_status("survived", "unknown")
    if rest:
        s = Table(title="surviving and undecided mutants (changes the properties do not catch)")
        for col in ("status", "mutant", "change"):
            s.add_column(col, overflow="fold")
        for r in rest:
            s.add_row(r.status, r.id, r.description + (f" ({r.detail})" if r.detail else ""))
        out.print(s)
