"""``prove``: prove every property of a spec, write its certificate and counterexample cases."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from medvla_safety.outputs.cli.app import (
    ExitCode,
    FormatOpt,
    SpecArg,
    app,
    check_format,
    err,
    load_or_exit,
    out,
)

__all__ = ["certificate_for", "print_proof", "prove"]


@app.command()
def prove(
    spec: SpecArg,
    fmt: FormatOpt = "table",
    certificate: Annotated[
        Path | None, typer.Option("--certificate", help="Write a proof certificate here (JSON).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Solver random seed.")] = 0,
    timeout_ms: Annotated[int, typer.Option(help="Limit per solver query (ms).")] = 10_000,
    k_max: Annotated[int, typer.Option(help="Largest k for k-induction.")] = 3,
    depth: Annotated[int, typer.Option(help="Unrolling depth for witnesses.")] = 8,
    spacer: Annotated[
        bool, typer.Option(help="Search inductive invariants (Spacer) when k-induction fails.")
    ] = True,
    prop: Annotated[
        list[str] | None,
        typer.Option("--property", "-p", help="Prove only this property (repeatable)."),
    ] = None,
    traces: Annotated[bool, typer.Option(help="Print witness traces too.")] = False,
    cases: Annotated[
        Path | None,
        typer.Option(help="Write each counterexample as a case file here (replay it in a plant)."),
    ] = None,
    plant: Annotated[
        str,
        typer.Option(
            help="Plant for --cases replays: spec (built from the spec), an installed plant, "
            "or package.module:Factory."
        ),
    ] = "spec",
    recheck: Annotated[
        bool,
        typer.Option(
            help="Have cvc5 re-check every PROVED verdict (when installed); one it does not "
            "confirm is UNKNOWN, and prove fails."
        ),
    ] = True,
) -> None:
    """Prove every property of SPEC: PROVED, REFUTED (with a counterexample) or UNKNOWN.

    Exit code 0 when all are proved, 1 when any is refuted, 2 when any is unknown (a PROVED
    verdict the cvc5 re-check does not confirm among them), 3 for a spec error.
    """
    check_format(fmt)
    from medvla_safety.analysis.prove import SolverOptions
    from medvla_safety.analysis.prove import prove as run_prove

    loaded = load_or_exit(spec)
    if prop:
        unknown = sorted(set(prop) - {p.id for p in loaded.properties})
        if unknown:
            err.print(f"[red]unknown property id(s): {', '.join(unknown)}[/]")
            raise typer.Exit(ExitCode.SPEC_ERROR)
    try:
        options = SolverOptions(
            seed=seed, timeout_ms=timeout_ms, k_max=k_max, bmc_depth=depth, spacer=spacer
        )
    except ValueError as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(ExitCode.USAGE) from None
    from rich.progress import Progress

    with Progress(console=err, transient=True, disable=fmt == "json" or not err.is_terminal) as bar:
        task = bar.add_task("proving", total=None)

        def progress(label: str, done: int, total: int) -> None:
            bar.update(task, description=f"proving {label}", completed=done, total=total)

        report = run_prove(
            loaded,
            options,
            only=set(prop) if prop else None,
            progress=progress,
            recheck=None if recheck else False,
        )
    if report.recheck is not None and report.recheck.disagreements:
        err.print(
            "[red]the cvc5 re-check disagrees with Z3: these verdicts are not PROVED[/]",
        )
        for line in report.recheck.disagreements:
            err.print(f"  {line}", markup=False, highlight=False)
    if certificate is not None:
        from medvla_safety.analysis.prove.certificate import Certificate

        Certificate.from_report(report).write(certificate)
    if cases is not None:
        from medvla_safety.analysis.fuzz.cases import trace_case, write_case

        for r in report.results:
            if r.verdict.value == "REFUTED" and r.trace is not None and r.kind == "action":
                path = write_case(trace_case(loaded, r, plant=plant), cases, f"trace-{r.id}")
                err.print(f"counterexample case: {path}", markup=False)
    if fmt == "json":
        out.print_json(json.dumps(report.to_json()))
    else:
        print_proof(report, traces)
        if certificate is not None:
            out.print(f"certificate written to {certificate}")
    raise typer.Exit(report.exit_code)


def print_proof(report: Any, traces: bool) -> None:
    """Print a proof report: one row per check, then the traces that matter."""
    colours = {"PROVED": "green", "REFUTED": "red", "UNKNOWN": "yellow"}
    table = Table(
        title=f"{report.spec.id} {report.spec.version}  (sha256 {report.spec.sha256[:12]}…)"
    )
    table.add_column("property")
    table.add_column("kind")
    table.add_column("verdict")
    table.add_column("evidence", overflow="fold")
    table.add_column("s", justify="right")
    for r in report.results:
        c = colours[r.verdict.value]
        evidence = r.message
        if r.core:
            evidence += f"\nrelies on: {', '.join(r.core)}"
        table.add_row(r.id, r.kind, f"[{c}]{r.verdict.value}[/]", evidence, f"{r.seconds:.3f}")
    out.print(table)
    for r in report.results:
        show = r.trace is not None and (r.verdict.value != "PROVED" or traces)
        if show:
            assert r.trace is not None
            title = {
                "counterexample": "counterexample",
                "witness": "witness",
                "counterexample-to-induction": "counterexample to induction (not from an "
                "initial state; add a lemma)",
            }[r.trace.kind]
            out.print(f"\n[bold]{r.id}[/]: {title}")
            out.print(r.trace.to_text(), markup=False, highlight=False)
        if traces:
            for name, t in r.witnesses.items():
                out.print(f"\n[bold]{r.id}[/]: witness for {name}")
                out.print(t.to_text(), markup=False, highlight=False)
    c = colours[report.verdict.value]
    out.print(
        f"\n[{c}]{report.verdict.value}[/] — {len(report.results)} checks in "
        f"{report.seconds:.2f} s with {report.solver}, seed {report.seed}"
    )
    if report.recheck is not None:
        out.print(report.recheck.summary(), markup=False, highlight=False)


def certificate_for(
    spec: Any, path: Path | None, *, key_file: Path | None = None, reprove: bool = False
) -> Any:
    """The certificate at ``path``, or one from proving ``spec`` now (exit when not proved).

    With ``key_file`` the certificate must be signed with that key; with ``reprove`` the spec
    is proved now even when a certificate is given (and both must prove it). A refused
    certificate exits with ``ExitCode.FAILED`` and says why.
    """
    from medvla_safety.analysis.prove import prove as run_prove
    from medvla_safety.analysis.prove.certificate import Certificate, check_certificate
    from medvla_safety.errors import CertificateError
    from medvla_safety.outputs.cli.app import ExitCode
    from medvla_safety.runtime.audit import read_key

    if key_file is not None and path is None:
        err.print("--certificate-key needs --certificate (the file whose signature it checks)")
        raise typer.Exit(ExitCode.USAGE)
    cert = None
    if path is not None:
        try:
            cert = Certificate.read(path, key=None if key_file is None else read_key(key_file))
            check_certificate(cert, spec.ref, [p.id for p in spec.properties])
        except CertificateError as exc:
            err.print(f"certificate refused: {exc}", markup=False, highlight=False)
            raise typer.Exit(ExitCode.FAILED) from None
        if not reprove:
            return cert
    report = run_prove(spec)
    if report.exit_code != 0:
        err.print(f"[red]{spec.id} is not proved ({report.verdict.value}); the gate refuses it[/]")
        raise typer.Exit(report.exit_code)
    return cert if cert is not None else Certificate.from_report(report)
