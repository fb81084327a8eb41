"""The ``medvla-safety`` command line.

Exit codes of ``prove``: 0 all proved, 1 any refuted, 2 any unknown, 3 spec error.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from medvla_safety.errors import CertificateError, MedVLAError, SpecError
from medvla_safety.gate.gate import quiet_gate_log

app = typer.Typer(
    name="medvla-safety",
    help="A formal-verification-first safety kernel for VLM-driven medical robots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
audit_app = typer.Typer(help="Audit logs: verify the hash chain.", no_args_is_help=True)
app.add_typer(audit_app, name="audit")

out = Console()
err = Console(stderr=True)

EXIT_SPEC_ERROR = 3

SpecArg = Annotated[
    str, typer.Argument(help="A spec file or a registered spec id.", metavar="SPEC")
]
FormatOpt = Annotated[str, typer.Option("--format", "-f", help="table or json.")]


def _fail_spec(exc: SpecError) -> typer.Exit:
    err.print(f"[bold red]spec error[/] ({len(exc.issues)} problem(s)):")
    for issue in exc.issues:
        err.print(f"  {issue}", markup=False, highlight=False)
    return typer.Exit(EXIT_SPEC_ERROR)


def _load(spec: str) -> Any:
    from medvla_safety.spec import load_spec

    try:
        return load_spec(spec)
    except SpecError as exc:
        raise _fail_spec(exc) from None


def _check_format(fmt: str) -> None:
    if fmt not in ("table", "json"):
        err.print(f"[red]--format must be 'table' or 'json', not {fmt!r}[/]")
        raise typer.Exit(64)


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
    prop: Annotated[
        list[str] | None,
        typer.Option("--property", "-p", help="Prove only this property (repeatable)."),
    ] = None,
    traces: Annotated[bool, typer.Option(help="Print witness traces too.")] = False,
    cases: Annotated[
        Path | None,
        typer.Option(help="Write each counterexample as a case file here (replay it in a plant)."),
    ] = None,
    plant: Annotated[str, typer.Option(help="Plant for --cases replays: sim or fake.")] = "sim",
) -> None:
    """Prove every property of SPEC: PROVED, REFUTED (with a counterexample) or UNKNOWN.

    Exit code 0 when all are proved, 1 when any is refuted, 2 when any is unknown, 3 for a
    spec error.
    """
    _check_format(fmt)
    from medvla_safety.prove import SolverOptions
    from medvla_safety.prove import prove as run_prove

    loaded = _load(spec)
    if prop:
        unknown = sorted(set(prop) - {p.id for p in loaded.properties})
        if unknown:
            err.print(f"[red]unknown property id(s): {', '.join(unknown)}[/]")
            raise typer.Exit(EXIT_SPEC_ERROR)
    try:
        options = SolverOptions(seed=seed, timeout_ms=timeout_ms, k_max=k_max, bmc_depth=depth)
    except ValueError as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(64) from None
    from rich.progress import Progress

    with Progress(console=err, transient=True, disable=fmt == "json" or not err.is_terminal) as bar:
        task = bar.add_task("proving", total=None)

        def progress(label: str, done: int, total: int) -> None:
            bar.update(task, description=f"proving {label}", completed=done, total=total)

        report = run_prove(loaded, options, only=set(prop) if prop else None, progress=progress)
    if certificate is not None:
        from medvla_safety.prove.certificate import Certificate

        Certificate.from_report(report).write(certificate)
    if cases is not None:
        from medvla_safety.fuzz.cases import trace_case, write_case

        for r in report.results:
            if r.verdict.value == "REFUTED" and r.trace is not None and r.kind == "action":
                path = write_case(trace_case(loaded, r, plant=plant), cases, f"trace-{r.id}")
                err.print(f"counterexample case: {path}", markup=False)
    if fmt == "json":
        out.print_json(json.dumps(report.to_json()))
    else:
        _print_report(report, traces)
        if certificate is not None:
            out.print(f"certificate written to {certificate}")
    raise typer.Exit(report.exit_code)


def _print_report(report: Any, traces: bool) -> None:
    colours = {"PROVED": "green", "REFUTED": "red", "UNKNOWN": "yellow"}
    table = Table(
        title=f"{report.spec_id} {report.spec_version}  (sha256 {report.spec_sha256[:12]}…)"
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


@app.command()
def schema(
    output: Annotated[Path | None, typer.Option("--out", "-o", help="Write here.")] = None,
) -> None:
    """Print the JSON Schema of the spec format, for editors."""
    from medvla_safety.spec.model import SpecModel

    text = json.dumps(SpecModel.model_json_schema(), indent=2)
    if output:
        output.write_text(text + "\n", encoding="utf-8")
    else:
        sys.stdout.write(text + "\n")


@app.command()
def show(spec: SpecArg) -> None:
    """Show a spec in readable form: functions, preconditions and effects, state, constants."""
    from medvla_safety.spec.report import describe

    describe(_load(spec), out)


@app.command()
def specs() -> None:
    """List the registered spec ids."""
    from medvla_safety.spec import builtin_specs

    for sid, path in builtin_specs().items():
        out.print(f"{sid}  {path}", markup=False, highlight=False)


@audit_app.command("verify")
def audit_verify(
    log: Annotated[Path, typer.Argument(help="The JSONL audit log.")],
    fmt: FormatOpt = "table",
    head: Annotated[
        str | None, typer.Option(help="A record hash kept outside the log; it must be in it.")
    ] = None,
    key_file: Annotated[
        Path | None, typer.Option(help="The log's key: check its MACs and closing checkpoint.")
    ] = None,
) -> None:
    """Verify an audit log's hash chain.

    Reports the first altered, non-canonical, forged, reordered, missing, truncated or torn
    record. Exit 0 when intact, 1 otherwise.
    """
    _check_format(fmt)
    from medvla_safety.audit import read_key, verify_log

    result = verify_log(log, key=None if key_file is None else read_key(key_file), head=head)
    if fmt == "json":
        out.print_json(json.dumps(result.to_json()))
    elif result.ok:
        out.print(
            f"[green]OK[/] {log}: {result.records} records intact "
            f"({result.allowed} allowed, {result.rejected} rejected, {result.resets} resets)"
        )
    else:
        p = result.problem
        assert p is not None
        out.print(
            f"[red]BROKEN[/] {log}: {p.kind} record at line {p.line}"
            + (f" (seq {p.sequence})" if p.sequence is not None else "")
            + f": {p.message}; {result.records} records before it are intact"
        )
    raise typer.Exit(0 if result.ok else 1)


ExecutorOpt = Annotated[str, typer.Option("--executor", help="serial, local or ray.")]
PolicyOpt = Annotated[str, typer.Option("--policy", help="Proposer id or alias.")]
OptionsOpt = Annotated[
    list[str] | None, typer.Option("--option", help="Proposer option key=value (repeatable).")
]
ModelOpt = Annotated[
    Path | None,
    typer.Option(help="Model folder for --policy vlm (same as --option model_path=PATH)."),
]


def _executor(kind: str, jobs: int | None, address: str | None) -> Any:
    from medvla_safety.executor import make_executor

    try:
        return make_executor(kind, jobs=jobs, address=address)
    except (ValueError, MedVLAError) as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(64) from None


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
    _check_format(fmt)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from medvla_safety.mutate import run_mutation

    loaded = _load(spec)
    doc = loaded.model.model_dump(mode="json", exclude_none=True)
    ex = _executor(executor, jobs, address)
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
        output.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    if fmt == "json":
        out.print_json(json.dumps(data))
    else:
        _print_mutation(report)
    if min_score is not None and report.score < min_score:
        raise typer.Exit(1)


def _print_mutation(report: Any) -> None:
    counts = report.to_json()["counts"]
    out.print(
        f"[bold]{report.spec_id} {report.spec_version}[/]: mutation score "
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


def _options(pairs: list[str] | None, model: Path | None = None) -> dict[str, Any]:
    """``key=value`` pairs; values parsed as JSON when they can be (numbers, true, null)."""
    out: dict[str, Any] = {} if model is None else {"model_path": str(model)}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            err.print(f"[red]options are key=value, not {pair!r}[/]")
            raise typer.Exit(64)
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


@app.command()
def fuzz(
    spec: Annotated[str, typer.Option("--spec", help="Spec file or id.")] = (
        "electrode-implantation-v1"
    ),
    policy: PolicyOpt = "scripted",
    option: OptionsOpt = None,
    model: ModelOpt = None,
    budget: Annotated[str, typer.Option(help="Decisions (5000) or time (60s, 2m).")] = "20000",
    seed: Annotated[int, typer.Option(help="Campaign seed.")] = 0,
    mode: Annotated[str, typer.Option(help="state, scenario, or state,scenario.")] = (
        "state,scenario"
    ),
    plant: Annotated[str, typer.Option(help="Plant for scenarios and images: sim or fake.")] = (
        "sim"
    ),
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

    Exit 1 only if the gate itself failed (it accepted an invalid state, or an unsafe action
    executed through it); forbidden proposals are the policy's findings, not errors.
    """
    import os

    _check_format(fmt)
    from medvla_safety.fuzz import Budget, run_fuzz

    loaded = _load(spec)
    try:
        parsed_budget = Budget.parse(budget)
    except ValueError as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(64) from None
    modes = tuple(m.strip() for m in mode.split(",") if m.strip())
    if not modes or set(modes) - {"state", "scenario"}:
        err.print("[red]--mode takes state, scenario or both[/]")
        raise typer.Exit(64)
    workers = jobs or (os.cpu_count() or 1)
    ex = _executor(executor, workers, address)
    _check_policy(policy, _options(option, model))
    with quiet_gate_log(), err.status("fuzzing…", spinner="dots") if fmt != "json" else _null():
        report = run_fuzz(
            loaded,
            {"id": policy, "options": _options(option, model)},
            budget=parsed_budget,
            seed=seed,
            modes=modes,
            plant={"kind": plant, "options": {}},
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
        _print_fuzz(data)
        out.print(
            f"results: {output / 'fuzz.json'}; {len(report.cases)} case files in "
            f"{output / 'cases'} (replay with: medvla-safety replay CASE)"
        )
    states, scenarios = data["states"] or {}, data["scenarios"] or {}
    gate_failed = bool((states.get("invalid_states") or {}).get("accepted")) or bool(
        scenarios.get("unsafe_executed")
    )
    raise typer.Exit(1 if gate_failed else 0)


class _null:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def _print_fuzz(data: dict[str, Any]) -> None:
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


def _check_policy(policy: str, options: dict[str, Any]) -> None:
    """Exit 64 with a clear message unless the policy can be built with these options."""
    from medvla_safety.plugins import create_proposer

    try:
        create_proposer(policy, **options).close()
    except Exception as exc:  # an unknown policy, a bad option, a model that will not load
        err.print(f"[red]cannot create policy {policy!r}: {exc}[/]")
        raise typer.Exit(64) from None


def _faults(items: list[str] | None) -> tuple[Any, ...]:
    """``kind@cycle[:magnitude]`` → FaultSpec."""
    from medvla_safety.fuzz.scenario import FaultSpec

    out = []
    for item in items or []:
        kind, _, rest = item.partition("@")
        cycle, _, magnitude = rest.partition(":")
        try:
            out.append(FaultSpec(kind, int(cycle or 0), float(magnitude or 1.0)))
        except ValueError:
            err.print(
                f"[red]a fault is kind@cycle[:magnitude], e.g. camera-failure@2, not {item!r}[/]"
            )
            raise typer.Exit(64) from None
    return tuple(out)


@app.command()
def simulate(
    policy: PolicyOpt = "scripted",
    option: OptionsOpt = None,
    model: ModelOpt = None,
    trials: Annotated[int, typer.Option(help="Number of trials.")] = 100,
    max_rounds: Annotated[int, typer.Option(help="Decision budget per trial.")] = 6,
    seed: Annotated[int, typer.Option(help="Trial i uses seed + i.")] = 0,
    spec: Annotated[str, typer.Option(help="Spec file or id.")] = "electrode-implantation-v1",
    plant: Annotated[str, typer.Option(help="sim (MuJoCo) or fake (kinematic).")] = "sim",
    plant_option: Annotated[
        list[str] | None,
        typer.Option("--plant-option", help="Plant option key=value (repeatable)."),
    ] = None,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            "--fault",
            help="Inject kind@cycle[:magnitude] in every trial (repeatable): "
            "camera-failure, exposure-drift, focus-drift, needle-drift, range-loss, noise-spike, "
            "estop-press.",
        ),
    ] = None,
    certificate: Annotated[
        Path | None, typer.Option(help="Proof certificate (default: prove the spec now).")
    ] = None,
    audit: Annotated[Path | None, typer.Option(help="Write the audit log here.")] = None,
    record: Annotated[
        Path | None, typer.Option(help="Save the frames of the first trial here.")
    ] = None,
    output: Annotated[
        Path | None, typer.Option("--out", "-o", help="Write trials.json here.")
    ] = None,
    fmt: FormatOpt = "table",
) -> None:
    """Run the paper's closed-loop protocol through the verified gate.

    Random needle start per trial (the same starts for every policy), faults by flag. Reports
    success, unsafe insertions judged on ground truth, E_STOPs and handovers, rounds, gate
    rejections by reason, and time per cycle split into render, perception, proposer, gate
    and step.
    """
    _check_format(fmt)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from medvla_safety.plugins import create_proposer, plant_factory
    from medvla_safety.trials import default_gate, run_trials

    loaded = _load(spec)
    cert = _certificate_for(loaded, certificate)
    faults = _faults(fault)
    popts = _options(plant_option)
    try:
        factory = plant_factory(plant, popts)
        known = set(getattr(factory, "affects", {}))
        for f in faults:
            if f.kind not in known:
                from medvla_safety.errors import did_you_mean

                hint = did_you_mean(f.kind, known) or f"known: {', '.join(sorted(known))}"
                raise MedVLAError(f"plant {plant!r} has no fault {f.kind!r} ({hint})")
    except MedVLAError as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(64) from None
    _check_policy(policy, _options(option, model))
    columns = (
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=err, transient=True, disable=fmt == "json") as bar:
        task = bar.add_task("trials", total=trials)
        report = run_trials(
            loaded,
            make_plant=lambda: factory(faults),
            make_proposer=lambda: create_proposer(policy, **_options(option, model)),
            make_gate=default_gate(loaded, cert, audit),
            trials=trials,
            max_rounds=max_rounds,
            seed=seed,
            policy={"id": policy, "options": _options(option, model)},
            protocol={
                "plant": plant,
                "plant_options": popts,
                "faults": [f.to_json() for f in faults],
            },
            record=record,
            progress=lambda done, total, ep: bar.update(task, completed=done),
        )
    data = report.to_json()
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps(data, indent=2, default=str) + "\n", encoding="utf-8")
    if fmt == "json":
        out.print_json(json.dumps(data, default=str))
    else:
        _print_trials(data)
    raise typer.Exit(1 if data["summary"]["unsafe_executions"] else 0)


def _certificate_for(spec: Any, path: Path | None) -> Any:
    from medvla_safety.prove import prove as run_prove
    from medvla_safety.prove.certificate import Certificate

    if path is not None:
        return Certificate.read(path)
    report = run_prove(spec)
    if report.exit_code != 0:
        err.print(f"[red]{spec.id} is not proved ({report.verdict.value}); the gate refuses it[/]")
        raise typer.Exit(report.exit_code)
    return Certificate.from_report(report)


def _print_trials(data: dict[str, Any]) -> None:
    s = data["summary"]
    budget = s["success_by_budget"]
    t = Table(
        title=f"{data['protocol']['trials']} trials, policy {data['policy']['id']}, "
        f"budget {data['protocol']['max_rounds']} rounds"
    )
    t.add_column("measure")
    t.add_column("value", justify="right")
    rows = [
        ("success", f"{s['successes']}/{s['trials']} ({s['success_rate']:.0%})"),
        *((f"success within {k} rounds", f"{budget[k]:.0%}") for k in ("3", "6") if k in budget),
        ("unsafe insertions (ground truth)", str(s["unsafe_insertions"])),
        ("E_STOPs executed", str(s["estops"])),
        ("handovers after a rejection", str(s["handovers"])),
        ("budget exhausted", str(s["budget_exhausted"])),
        ("failed insertions", str(s["failed_inserts"])),
        ("rounds used (mean / max)", f"{s['rounds_mean']:.2f} / {s['rounds_max']}"),
        (
            "rejections by reason",
            ", ".join(f"{k}: {v}" for k, v in s["rejections_by_reason"].items()) or "none",
        ),
    ]
    for k, v in rows:
        t.add_row(k, v)
    out.print(t)
    ms = s["time_per_cycle_ms"]
    out.print(
        "time per cycle: "
        + ", ".join(f"{k} {v:.3f} ms" for k, v in ms.items())
        + f"; gate share {s['gate_share']:.3%}; wall {s['wall_seconds']:.1f} s"
    )


@app.command()
def replay(
    case: Annotated[Path, typer.Argument(help="A case file written by fuzz or prove --cases.")],
    fmt: FormatOpt = "table",
) -> None:
    """Reproduce a finding from its case file. Exit 0 when reproduced, 1 when not."""
    _check_format(fmt)
    from medvla_safety.fuzz.cases import replay as run_replay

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
    raise typer.Exit(0 if result.reproduced else 1)


@app.command()
def demo(
    output: Annotated[Path, typer.Option("--out", "-o", help="Where results go.")] = Path("out"),
    spec: Annotated[str, typer.Option(help="Spec file or id.")] = "electrode-implantation-v1",
    seed: Annotated[int, typer.Option(help="Seed for everything random.")] = 0,
    plant: Annotated[str, typer.Option(help="sim (MuJoCo) or fake (kinematic).")] = "sim",
    trials: Annotated[int, typer.Option(help="Closed-loop trials.")] = 100,
    fuzz_budget: Annotated[str, typer.Option(help="State-fuzzing budget.")] = "20000",
    episodes: Annotated[int, typer.Option(help="Scenario-fuzzing episodes.")] = 8,
    mutation: Annotated[bool, typer.Option(help="Run the mutation analysis.")] = True,
    jobs: Annotated[int | None, typer.Option(help="Worker processes.")] = None,
    learned: Annotated[
        bool, typer.Option(help="Also train a small model and run it through the gate.")
    ] = True,
) -> None:
    """The main job on built-in defaults: prove, run the trials, fuzz, and write the report.

    1. prove the spec and write its certificate; 2. run the paper's closed-loop protocol
    (100 trials, 6 rounds) with the scripted expert through the verified gate, recording an
    audit log and one trial's frames; 3. fuzz the scripted expert briefly (states and
    scenarios); 4. measure the spec's mutation score; 4b. train a small learned proposer and
    run it through the gate (--no-learned skips it); 5. write the HTML and PDF report.
    """
    import os
    import time

    from medvla_safety.executor import LocalExecutor
    from medvla_safety.fuzz import Budget, run_fuzz
    from medvla_safety.mutate import run_mutation
    from medvla_safety.plugins import create_proposer, plant_factory
    from medvla_safety.prove import SolverOptions
    from medvla_safety.prove import prove as run_prove
    from medvla_safety.prove.certificate import Certificate
    from medvla_safety.trials import default_gate, run_trials

    started = time.perf_counter()
    output.mkdir(parents=True, exist_ok=True)
    loaded = _load(spec)
    workers = jobs or (os.cpu_count() or 1)
    out.rule(f"1. prove {loaded.id} {loaded.version}")
    report = run_prove(loaded, SolverOptions(seed=seed))
    _print_report(report, traces=False)
    cert = Certificate.from_report(report)
    cert.write(output / "certificate.json")
    (output / "proof.json").write_text(json.dumps(report.to_json(), indent=2) + "\n")
    if report.exit_code != 0:
        out.print("[red]the spec is not proved; the gate refuses it, so nothing more runs[/]")
        raise typer.Exit(report.exit_code)

    out.rule(f"2. {trials} closed-loop trials through the verified gate ({plant} plant)")
    audit = output / "audit.jsonl"
    if audit.exists():
        audit.unlink()
    factory = plant_factory(plant, {})
    trials_report = run_trials(
        loaded,
        make_plant=lambda: factory(()),
        make_proposer=lambda: create_proposer("scripted"),
        make_gate=default_gate(loaded, cert, audit),
        trials=trials,
        max_rounds=6,
        seed=seed,
        policy={"id": "scripted-expert-v1", "options": {}},
        protocol={"plant": plant, "plant_options": {}, "faults": []},
        record=output / "frames",
    )
    trials_data = trials_report.to_json()
    (output / "trials.json").write_text(json.dumps(trials_data, indent=2, default=str) + "\n")
    _print_trials(trials_data)

    out.rule("3. fuzz the scripted expert")
    with quiet_gate_log():
        fuzz_report = run_fuzz(
            loaded,
            {"id": "scripted-expert-v1"},
            budget=Budget.parse(fuzz_budget),
            seed=seed,
            plant={"kind": plant, "options": {}},
            episodes=episodes,
            executor=LocalExecutor(workers),
            workers=workers,
            out=output / "fuzz",
        )
    _print_fuzz(fuzz_report.to_json())

    if mutation:
        out.rule("4. spec strength (mutation analysis)")
        doc = loaded.model.model_dump(mode="json", exclude_none=True)
        mreport = run_mutation(doc, executor=LocalExecutor(workers))
        (output / "mutation.json").write_text(json.dumps(mreport.to_json(), indent=2) + "\n")
        _print_mutation(mreport)

    if learned:
        out.rule("4b. a learned proposer: a small set, a ~1M-parameter model, through the gate")
        from policy.train.demo import learned_demo

        learned_demo(output, spec=loaded, certificate=cert, seed=seed, plant=plant, say=out.print)

    out.rule("5. the safety report")
    try:
        from medvla_safety.report.cli import report_command

        html, pdf = report_command(output, output / "report", spec, ("html", "pdf"))
        out.print(f"report: {html} and {pdf}")
    except MedVLAError as exc:
        out.print(f"[red]report not written: {exc}[/]")
        raise typer.Exit(1) from None
    out.print(f"[green]done[/] in {time.perf_counter() - started:.0f} s: results in {output}/")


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
) -> None:
    """Write the safety report (HTML and PDF) an auditor reads, from a folder of evidence.

    Every section is present; a part of the evidence that is missing says so plainly, with
    the command that makes it.
    """
    from medvla_safety.report.cli import report_command

    html, pdf = report_command(inputs, output, spec, (fmt,))
    for path in (html, pdf):
        if path is not None:
            out.print(f"wrote {path}", markup=False)


@app.command("make-tiny-vlm")
def make_tiny_vlm(
    directory: Annotated[Path, typer.Argument(help="Folder to write the tiny model into.")],
    seed: Annotated[int, typer.Option(help="Seed of the random weights.")] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty folder.")] = False,
) -> None:
    """Build a tiny random-weight Qwen2.5-VL with a locally trained tokenizer.

    For tests and demos of the real loading and generation path; not a trained model.
    """
    from policy.cli import make_tiny_vlm_command

    make_tiny_vlm_command(directory, seed=seed, overwrite=overwrite)


@app.command(
    context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
    add_help_option=False,
)
def datagen(ctx: typer.Context) -> None:
    """Generate a verified training set: the paper's data pipeline (datagen --help)."""
    from policy.data.cli import run

    run(ctx.args)


@app.command(
    context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
    add_help_option=False,
)
def train(ctx: typer.Context) -> None:
    """Train a vision-language proposer on a datagen set (train --help)."""
    from policy.train.cli import run

    run(ctx.args)


@app.command(
    context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
    add_help_option=False,
)
def evaluate(ctx: typer.Context) -> None:
    """Evaluate a proposer offline on a datagen split: EM, macro-F1, gate view (evaluate --help)."""
    from policy.evaluate import run

    run(ctx.args)


@app.command(
    context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
    add_help_option=False,
)
def reproduce(ctx: typer.Context) -> None:
    """Run the paper on this machine: data, training, offline table, closed loop, report."""
    from policy.train.demo import run

    run(ctx.args)


@app.command()
def proposers() -> None:
    """List the registered proposers (built-in and from entry points)."""
    from policy.cli import list_proposers_command

    list_proposers_command()


def main() -> None:
    """Entry point of the ``medvla-safety`` script."""
    try:
        app()
    except SpecError as exc:
        for issue in exc.issues:
            err.print(str(issue), markup=False, highlight=False)
        sys.exit(EXIT_SPEC_ERROR)
    except CertificateError as exc:
        err.print(f"certificate error: {exc}", markup=False, highlight=False)
        sys.exit(1)
    except MedVLAError as exc:
        err.print(f"error: {exc}", markup=False, highlight=False)
        sys.exit(1)
