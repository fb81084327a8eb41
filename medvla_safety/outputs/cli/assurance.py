"""``assurance``: the GSN assurance case, from the spec and a folder of evidence."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from medvla_safety.outputs.cli.app import ExitCode, FormatOpt, SpecArg, app, check_format, err, out

if TYPE_CHECKING:
    from medvla_safety.outputs.assurance.model import AssuranceCase

__all__ = ["assurance"]


@app.command()
def assurance(
    spec: SpecArg,
    evidence: Annotated[
        Path,
        typer.Option(
            "--evidence",
            help="Folder with proof.json, certificate.json, certify.json, mutation.json, "
            "fuzz/, trials.json, junit.xml (what demo writes; any may be missing).",
        ),
    ] = Path("out"),
    output: Annotated[
        Path, typer.Option("--out", "-o", help="Write the case here, as gsn2x YAML.")
    ] = Path("out/assurance.gsn.yaml"),
    junit: Annotated[
        Path | None,
        typer.Option(help="A junit XML test report (default: junit.xml in the evidence)."),
    ] = None,
    tests: Annotated[
        Path | None,
        typer.Option(
            help="Your tests folder: the tests that name each property are its evidence "
            "(default: the checkout's tests/ for a spec this project ships; none otherwise)."
        ),
    ] = None,
    svg: Annotated[
        Path | None, typer.Option(help="Also write the figures (SVG) into this folder.")
    ] = None,
    key_file: Annotated[
        Path | None,
        typer.Option(
            help="The user's certificate key (audit key format): certificate.json must be "
            "signed with it, or no proof is taken as evidence."
        ),
    ] = None,
    fmt: FormatOpt = "table",
    list_tests: Annotated[
        bool,
        typer.Option(
            "--list-tests",
            help="Only print the pytest arguments that run the tests naming a property "
            "(for pytest --junitxml; what make demo runs), one per line, and exit.",
        ),
    ] = False,
) -> None:
    """Write the GSN assurance case: the hazards are controlled, argued down to the evidence.

    A strategy per hazard, a goal per risk control (property), and under each the checked
    evidence: the Z3 verdict with the certificate hash, the cvc5 re-check, the tests that
    name it (pass/fail from --junit), fuzz coverage, the mutants it kills; then the spec's
    well-formedness and strength and the gate in operation (fuzzing, closed-loop trials).
    Evidence that is missing, failed, UNKNOWN or made for another spec text leaves its goal
    undeveloped (red). No file is taken at its word: certificate.json is verified (content
    hash, spec text, signature with --key-file) and re-checked now with cvc5, and proof.json
    and certify.json must agree with it. Exit 0 only when the top goal is supported; 1
    otherwise.
    """
    import json

    from medvla_safety.outputs.assurance import build_case
    from medvla_safety.outputs.cli.app import load_or_exit

    check_format(fmt)
    if list_tests:
        _list_tests(spec, tests)
        return
    if not evidence.is_dir():
        err.print(f"--evidence {evidence} is not a folder", markup=False, highlight=False)
        raise typer.Exit(ExitCode.USAGE)
    if tests is not None and not tests.is_dir():
        err.print(f"--tests {tests} is not a folder", markup=False, highlight=False)
        raise typer.Exit(ExitCode.USAGE)
    loaded = load_or_exit(spec)
    key = None
    if key_file is not None:
        from medvla_safety.runtime.audit import read_key

        key = read_key(key_file)
    case = build_case(loaded, evidence, tests_dir=tests, junit=junit, key=key)
    written = _write_case(case, output, svg)
    gaps = [
        {"id": n.id, "text": n.text, "why": case.why(n.id)}
        for n in case.gaps()
        if n.type != "Solution"
    ]
    if fmt == "json":
        out.print_json(
            json.dumps(
                {
                    "spec": case.spec.to_json(),
                    "top_goal": case.status(case.root).value,
                    "counts": case.counts(),
                    "undeveloped": gaps,
                    "seconds": case.seconds,
                    "files": [str(p) for p in written],
                }
            )
        )
    else:
        table = Table(title=f"undeveloped claims ({len(gaps)})", show_lines=False)
        table.add_column("node")
        table.add_column("why")
        for g in gaps:
            table.add_row(g["id"], g["why"])
        if gaps:
            out.print(table)
        c = case.counts()
        colour = "green" if case.supported else "red"
        out.print(
            f"[{colour}]top goal {case.status(case.root).value}[/]: {c['supported']} supported, "
            f"{c['unsupported']} unsupported, {c['undeveloped']} undeveloped "
            f"(built in {case.seconds:.2f} s)"
        )
        for path in written:
            out.print(f"wrote {path}", markup=False)
    raise typer.Exit(ExitCode.OK if case.supported else ExitCode.FAILED)


def _write_case(case: AssuranceCase, output: Path, svg: Path | None) -> list[Path]:
    """Write the case as gsn2x YAML (and its figures to ``svg``); the files written."""
    from medvla_safety.outputs.assurance.figure import overview_svg, strategy_svg
    from medvla_safety.outputs.assurance.gsn2x import dump_gsn2x

    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(dump_gsn2x(case), encoding="utf-8")
    written = [output]
    if svg is not None:
        svg.mkdir(parents=True, exist_ok=True)
        (svg / "overview.svg").write_text(overview_svg(case), encoding="utf-8")
        written.append(svg / "overview.svg")
        for s in case.by_id[case.root].supported_by:
            (svg / f"{s}.svg").write_text(strategy_svg(case, s), encoding="utf-8")
            written.append(svg / f"{s}.svg")
    return written


def _list_tests(spec: str, tests: Path | None) -> None:
    """Print the pytest arguments of the tests that name a property of ``spec``."""
    from medvla_safety.outputs.cli.app import load_or_exit
    from medvla_safety.outputs.evidence.traceability import (
        evidence_tests_dir,
        find_tests,
        pytest_selection,
    )

    loaded = load_or_exit(spec)
    folder = evidence_tests_dir(loaded, tests)
    if folder is None or not folder.is_dir():
        where = f"at {tests}" if tests else f"for {loaded.id}, a spec this project does not ship"
        err.print(f"no tests folder {where} (pass --tests DIR)", markup=False, highlight=False)
        raise typer.Exit(ExitCode.USAGE)
    selection = pytest_selection(find_tests(folder, [p.id for p in loaded.properties]))
    if not selection:
        err.print(f"no test in {folder} names a property of {loaded.id}", markup=False)
        raise typer.Exit(ExitCode.FAILED)
    print("\n".join(selection))  # plain lines for the shell, never wrapped
