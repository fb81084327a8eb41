"""``mutate``: measure the spec's strength by proving its mutants."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from medvla_safety.outputs.cli.app import (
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
    from medvla_safety.analysis.mutate import MutationArtefact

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
    seed: Annotated[int, typer.Option(help="Z3's random seed (recorded in the JSON).")] = 0,
    first_killer: Annotated[
        bool,
        typer.Option(
            "--first-killer",
            help="Stop at each mutant's first refutation (faster; per-property kills are then "
            "not counted in reports).",
        ),
    ] = False,
) -> None:
    """Measure the spec's strength: prove mutants of SPEC and report the mutation score.

    A mutant is killed when a property is refuted for it; survivors are changes the
    properties would not catch, listed for review. Mutants Z3 proves equivalent to the
    original are excluded, with their proof; the score is over the non-equivalent design
    mutants (the time base and the shield among them: they are proved, never assumed
    equivalent), and mutants of the requirement or of the world assumptions are counted
    apart.
    """
    check_format(fmt)

    from medvla_safety.analysis.mutate import run_mutation

    loaded = load_or_exit(spec)
    from medvla_safety.runtime.spec.document import spec_document

    doc = spec_document(loaded)
    ex = make_executor_or_exit(executor, jobs, address)
    with progress_bar(disable=fmt == "json") as bar:
        task = bar.add_task("proving mutants", total=None)
        report = run_mutation(
            doc,
            executor=ex,
            options={"seed": seed},
            killers="first" if first_killer else "all",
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
    """Print the mutation score, the score by operator, the equivalence proofs and survivors."""
    counts = mutation.counts
    cats = mutation.categories
    score = "no" if mutation.score is None else f"{mutation.score:.0%}"
    if cats:
        design = cats.get("design", {})
        judged = sum(design.get(s, 0) for s in ("killed", "survived", "unknown"))
        out.print(
            f"[bold]{mutation.spec.id} {mutation.spec.version}[/]: {score} of non-equivalent "
            f"mutants killed — {design.get('killed', 0)} of {judged} design mutants; "
            f"{mutation.equivalent or 0} proved equivalent (excluded), "
            f"{counts.get('invalid', 0)} invalid; in {mutation.seconds:.1f} s (seed "
            f"{mutation.seed})"
        )
        for cat, what in (
            ("requirement", "requirement-only (constants only properties read)"),
            ("assumption", "assumption-only (environment, domains, hidden effects)"),
        ):
            row = cats.get(cat, {})
            n = sum(row.get(s, 0) for s in ("killed", "survived", "unknown"))
            out.print(
                f"  {what}: {n} — {row.get('killed', 0)} killed, {row.get('survived', 0)} "
                f"survived, {row.get('unknown', 0)} undecided (reported apart)"
            )
        if mutation.raw_score is not None:
            out.print(f"  raw score (every mutant that loads): {mutation.raw_score:.0%}")
    else:
        out.print(
            f"[bold]{mutation.spec.id} {mutation.spec.version}[/]: mutation score "
            f"{score} — {counts.get('killed', 0)} killed, {counts.get('survived', 0)} "
            f"survived, {counts.get('unknown', 0)} undecided, {counts.get('invalid', 0)} "
            f"invalid, in {mutation.seconds:.1f} s"
        )
    t = Table(title="by operator")
    for col in ("operator", "killed", "judged", "equivalent"):
        t.add_column(col)
    for op, row in mutation.by_operator().items():
        t.add_row(
            op,
            str(row["killed"]),
            str(row["killed"] + row["survived"] + row["unknown"]),
            str(row.get("equivalent", 0)),
        )
    out.print(t)
    equivalent = mutation.with_status("equivalent")
    if equivalent:
        e = Table(title="mutants proved equivalent (excluded from the score)")
        for col in ("mutant", "change", "proof"):
            e.add_column(col, overflow="fold")
        for r in equivalent:
            e.add_row(r.id, r.description, _proof_text(r.equivalence) or r.detail)
        out.print(e)
    rest = mutation.with_status("survived", "unknown")
    if rest:
        s = Table(title="surviving and undecided mutants (changes the properties do not catch)")
        for col in ("status", "kind", "mutant", "change"):
            s.add_column(col, overflow="fold")
        for r in rest:
            what = r.description + (f" ({r.detail})" if r.detail else "")
            s.add_row(r.status, f"{r.category}: {r.change}" if r.change else r.category, r.id, what)
        out.print(s)


def _proof_text(proof: dict[str, Any] | None) -> str:
    """The equivalence proof in one cell: each query and Z3's answer."""
    if not proof:
        return ""
    lines = [f"{proof.get('verdict')} over the {proof.get('over')}: {proof.get('method', '')}"]
    lines += [f"{q.get('claim')}? {q.get('answer')}" for q in proof.get("queries", [])]
    if proof.get("lemmas"):
        lines.append(f"states restricted to lemmas: {', '.join(proof['lemmas'])}")
    return "\n".join(lines)
