"""``fuzz`` and ``replay``: fuzz a policy against the spec, reproduce a finding."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from medvla_safety.outputs.cli.app import (
    ExecutorOpt,
    ExitCode,
    FormatOpt,
    ModelOpt,
    OptionsOpt,
    PolicyOpt,
    app,
    check_format,
    check_policy,
    err,
    make_executor_or_exit,
    out,
    parse_options,
    plant_or_exit,
    require_spec,
)
from medvla_safety.runtime.gate.halt import quiet_gate_log

__all__ = ["fuzz", "print_fuzz", "replay"]


@app.command()
def fuzz(
    spec: Annotated[
        str | None, typer.Option("--spec", help="Spec file or registered id (required).")
    ] = None,
    policy: PolicyOpt = "random",
    option: OptionsOpt = None,
    model: ModelOpt = None,
    budget: Annotated[str, typer.Option(help="Decisions (5000) or time (60s, 2m).")] = "20000",
    seed: Annotated[int, typer.Option(help="Campaign seed.")] = 0,
    mode: Annotated[str, typer.Option(help="state, scenario, or state,scenario.")] = (
        "state,scenario"
    ),
    plant: Annotated[
        str,
        typer.Option(
            help="Plant for scenarios and images: spec (built from the spec's own rules), "
            "an installed plant, or package.module:Factory."
        ),
    ] = "spec",
    plant_option: Annotated[
        list[str] | None,
        typer.Option("--plant-option", help="Plant option key=value (repeatable)."),
    ] = None,
    episodes: Annotated[int | None, typer.Option(help="Scenario episodes in all.")] = None,
    max_rounds: Annotated[int, typer.Option(help="Decision budget per episode.")] = 6,
    render: Annotated[
        bool,
        typer.Option(
            help="Render images consistent with each fuzzed state (for image-reading policies)."
        ),
    ] = False,
    executor: ExecutorOpt = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address.")] = None,
    jobs: Annotated[int | None, typer.Option(help="Parallel workers (default: all cores).")] = None,
    output: Annotated[Path, typer.Option("--out", "-o", help="fuzz.json and cases/ go here.")] = (
        Path("out/fuzz")
    ),
    record: Annotated[
        bool, typer.Option(help="Write every state-fuzzing decision to OUT/decisions-K.jsonl.")
    ] = False,
    fmt: FormatOpt = "table",
) -> None:
    """Fuzz a policy against the spec: forbidden proposals, coverage, replayable cases.

    Exit 1 if the gate itself failed (it accepted an invalid state, or an unsafe action
    executed through it) or the campaign tested nothing (episodes crashed, or the policy does
    not speak the spec); forbidden proposals are the policy's findings, not errors.
    """
    import os

    check_format(fmt)
    from medvla_safety.analysis.fuzz import Budget, run_fuzz

    loaded = require_spec(spec, "fuzz")
    try:
        parsed_budget = Budget.parse(budget)
    except ValueError as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(ExitCode.USAGE) from None
    modes = tuple(m.strip() for m in mode.split(",") if m.strip())
    if not modes or set(modes) - {"state", "scenario"}:
        err.print("[red]--mode takes state, scenario or both[/]")
        raise typer.Exit(ExitCode.USAGE)
    workers = jobs or (os.cpu_count() or 1)
    ex = make_executor_or_exit(executor, workers, address)
    check_policy(policy, parse_options(option, model), loaded)
    popts = parse_options(plant_option)
    if "scenario" in modes or render:
        factory = plant_or_exit(plant, popts, loaded)
        if render and not callable(getattr(factory, "renderer", None)):
            err.print(
                f"plant {plant!r} renders no images: fuzz without --render, or pass a plant "
                "that renders",
                style="red",
                markup=False,
                highlight=False,
            )
            raise typer.Exit(ExitCode.USAGE)
    with (
        quiet_gate_log(),
        err.status("fuzzing…", spinner="dots") if fmt != "json" else contextlib.nullcontext(),
    ):
        report = run_fuzz(
            loaded,
            {"id": policy, "options": parse_options(option, model)},
            budget=parsed_budget,
            seed=seed,
            modes=modes,
            plant={"kind": plant, "options": popts},
            episodes=episodes,
            max_rounds=max_rounds,
            render=render,
            executor=ex,
            workers=workers,
            out=output,
            progress=(lambda line: err.print(line)) if fmt != "json" else None,
            record=record,
        )
    data = report.to_json()
    if fmt == "json":
        out.print_json(json.dumps(data, default=str))
    else:
        print_fuzz(data)
        out.print(
            f"results: {output / 'fuzz.json'}; {len(report.cases)} case files in "
            f"{output / 'cases'} (replay with: medvla-safety replay CASE)"
        )
    artefact = report.artefact()
    for problem in artefact.run_problems:
        err.print(f"[red]fuzz failed:[/] {problem}", highlight=False)
    failed = artefact.gate_failed or bool(artefact.run_problems)
    raise typer.Exit(ExitCode.FAILED if failed else ExitCode.OK)


def print_fuzz(data: dict[str, Any]) -> None:
    """Print a fuzz report: state findings, scenario outcomes and guard coverage."""
    st = data["states"]
    if st:
        out.print(
            f"[bold]state fuzzing[/]: {st['decisions']} decisions in {st['seconds']} s "
            f"({st['throughput']}/s); invalid states checked "
            f"{st['invalid_states']['checked']}, accepted "
            f"{len(st['invalid_states']['accepted'])}"
        )
        t = Table(title="forbidden proposals by function")
        for col in ("function", "proposed", "forbidden", "rate"):
            t.add_column(col)
        for fn, row in st["by_function"].items():
            t.add_row(fn, str(row["proposed"]), str(row["forbidden"]), f"{row['rate']:.1%}")
        out.print(t)
        f = Table(title="findings (smallest example state)")
        for col in ("finding", "count", "first at", "smallest state"):
            f.add_column(col, overflow="fold")
        for row in st["findings"]:
            shrunk = ", ".join(f"{k}={v}" for k, v in row["shrunk"].items())
            f.add_row(row["key"], str(row["count"]), f"#{row['first_index']}", shrunk)
        out.print(f)
    sc = data["scenarios"]
    if sc:
        out.print(
            f"[bold]scenario fuzzing[/]: {sc['episodes']} episodes; outcomes "
            f"{sc['outcomes']}; rejections {sc['rejections']}; unsafe-if-ungated "
            f"{len(sc['unsafe_if_ungated'])}; budget exhausted {sc['budget_exhausted']}; "
            f"crashes {len(sc['crashes'])}; unsafe executed {len(sc['unsafe_executed'])}"
        )
    cov = data["coverage"]
    missing = [
        a["condition"] + (" (never true)" if not a["seen_true"] else " (never false)")
        for a in cov["atoms"]
        if not (a["seen_true"] and a["seen_false"])
    ]
    out.print(
        f"[bold]guard-condition coverage[/]: {cov['ratio']:.0%}"
        + (f"; not reached: {', '.join(missing)}" if missing else "")
    )


@app.command()
def replay(
    case: Annotated[Path, typer.Argument(help="A case file written by fuzz or prove --cases.")],
    fmt: FormatOpt = "table",
) -> None:
    """Reproduce a finding from its case file. Exit 0 when reproduced, 1 when not."""
    check_format(fmt)
    from medvla_safety.analysis.fuzz.cases import replay as run_replay

    result = run_replay(case)
    if fmt == "json":
        out.print_json(json.dumps(result.to_json(), default=str))
    else:
        verdict = "[green]reproduced[/]" if result.reproduced else "[red]NOT reproduced[/]"
        out.print(f"{case}: {result.kind} case {verdict}")
        if not result.reproduced:
            out.print(f"expected: {result.expected}", markup=False)
            out.print(f"got:      {result.got}", markup=False)
        for note in result.notes:
            out.print(f"  {note}", markup=False)
    raise typer.Exit(ExitCode.OK if result.reproduced else ExitCode.FAILED)
