"""``simulate``: closed-loop trials through the verified gate, for any spec, policy and plant."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from medvla_safety.outputs.cli.app import (
    ExitCode,
    FormatOpt,
    ModelOpt,
    OptionsOpt,
    PolicyOpt,
    app,
    check_format,
    check_policy,
    err,
    out,
    parse_options,
    plant_or_exit,
    progress_bar,
    require_spec,
    write_json,
)
from medvla_safety.outputs.cli.prove import certificate_for

if TYPE_CHECKING:
    from medvla_safety.runtime.trials import TrialsArtefact

__all__ = ["finish_trials", "parse_faults", "print_trials", "run_simulation", "simulate"]


@app.command()
def simulate(
    policy: PolicyOpt = "random",
    option: OptionsOpt = None,
    model: ModelOpt = None,
    trials: Annotated[int, typer.Option(help="Number of trials.")] = 100,
    max_rounds: Annotated[int, typer.Option(help="Decision budget per trial.")] = 6,
    seed: Annotated[int, typer.Option(help="Trial i uses seed + i.")] = 0,
    spec: Annotated[str | None, typer.Option(help="Spec file or registered id (required).")] = None,
    plant: Annotated[
        str,
        typer.Option(
            help="spec (built from the spec's own rules), an installed plant, or "
            "package.module:Factory."
        ),
    ] = "spec",
    plant_option: Annotated[
        list[str] | None,
        typer.Option("--plant-option", help="Plant option key=value (repeatable)."),
    ] = None,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            "--fault",
            help="Inject kind@cycle[:magnitude] in every trial (repeatable); the kinds are "
            "the spec's task.faults (`medvla-safety show SPEC` lists them).",
        ),
    ] = None,
    certificate: Annotated[
        Path | None, typer.Option(help="Proof certificate (default: prove the spec now).")
    ] = None,
    certificate_key: Annotated[
        Path | None,
        typer.Option(help="The user's key (audit key format): the certificate must be signed."),
    ] = None,
    reprove: Annotated[
        bool, typer.Option(help="Prove the spec now even with --certificate (trust no file).")
    ] = False,
    audit: Annotated[Path | None, typer.Option(help="Write the audit log here.")] = None,
    record: Annotated[
        Path | None, typer.Option(help="Save the frames of the first trial here.")
    ] = None,
    output: Annotated[
        Path | None, typer.Option("--out", "-o", help="Write trials.json here.")
    ] = None,
    fmt: FormatOpt = "table",
    shield: Annotated[
        bool,
        typer.Option(help="Gate every low-level command (a low-level policy a plugin runs)."),
    ] = False,
) -> None:
    """Run closed-loop trials through the verified gate.

    One start per trial (the same starts for every policy), faults by flag. Reports success,
    unsafe executions of the spec's goal function judged on ground truth, runs ended by its
    halt function and handovers, rounds, gate rejections by reason, and time per cycle split
    into render, perception, proposer, gate and step. Exit 1 when an unsafe action executed,
    or when the run tested nothing (a trial raised, the policy does not speak the spec, the
    plant does not give its state); exit 64 for a policy or a plant written for another task.
    """
    check_format(fmt)
    from medvla_safety.outputs.cli.plugins import runner_of

    loaded = require_spec(spec, "simulate")
    cert = certificate_for(loaded, certificate, key_file=certificate_key, reprove=reprove)
    faults = parse_faults(fault)
    popts = parse_options(plant_option)
    runner = runner_of(policy)
    if runner is not None:  # a policy a plugin runs itself (low-level control)
        kw: dict[str, Any] = {"trials": trials, "max_rounds": max_rounds, "seed": seed}
        kw.update(plant_options=popts, faults=faults, audit=audit, fmt=fmt)
        kw.update(finish=lambda artefact: finish_trials(artefact, output, fmt))
        raise typer.Exit(runner(loaded, cert, policy, model, shield=shield, **kw))
    factory = plant_or_exit(plant, popts, loaded, faults)
    options = parse_options(option, model)
    check_policy(policy, options, loaded)
    try:
        report = run_simulation(
            loaded,
            factory,
            policy,
            options,
            trials=trials,
            max_rounds=max_rounds,
            seed=seed,
            certificate=cert,
            audit=audit,
            faults=faults,
            protocol={"plant": plant, "plant_options": popts},
            record=record,
            show_progress=fmt != "json",
        )
    except Exception as exc:  # a trial that raised: the run tested nothing past it
        err.print(
            f"simulate failed: a trial raised {type(exc).__name__}: {exc}",
            style="red",
            markup=False,
            highlight=False,
        )
        raise typer.Exit(ExitCode.FAILED) from None
    raise typer.Exit(finish_trials(report.artefact(), output, fmt))


def finish_trials(artefact: TrialsArtefact, output: Path | None, fmt: str) -> int:
    """Write ``trials.json``, print the figures; the exit code.

    1 on unsafe executions, and on a run that tested nothing (its reasons are printed:
    :func:`medvla_safety.analysis.problems.trials_problems`, the rules ``fuzz`` uses too).
    """
    from medvla_safety.analysis.problems import trials_problems

    data = artefact.model_dump(mode="json")
    if output is not None:
        write_json(output, data)
    if fmt == "json":
        out.print_json(json.dumps(data, default=str))
    else:
        print_trials(artefact)
    problems = trials_problems(artefact)
    for problem in problems:
        err.print(f"simulate failed: {problem}", style="red", markup=False, highlight=False)
    return ExitCode.FAILED if artefact.unsafe or problems else ExitCode.OK


def run_simulation(
    spec: Any,
    factory: Any,
    policy: str,
    options: dict[str, Any],
    *,
    trials: int,
    max_rounds: int,
    seed: int,
    certificate: Any,
    audit: Path | None,
    faults: tuple[Any, ...] = (),
    protocol: dict[str, Any] | None = None,
    record: Path | None = None,
    show_progress: bool = True,
) -> Any:
    """The trials' :class:`~medvla_safety.runtime.trials.TrialsReport`, with a progress bar."""
    from medvla_safety.analysis.plugins import create_proposer
    from medvla_safety.runtime.trials import default_gate, run_trials

    with progress_bar(disable=not show_progress) as bar:
        task = bar.add_task("trials", total=trials)
        return run_trials(
            spec,
            make_plant=lambda: factory(faults),
            make_proposer=lambda: create_proposer(policy, **options),
            make_gate=default_gate(spec, certificate, audit),
            trials=trials,
            max_rounds=max_rounds,
            seed=seed,
            policy={"id": policy, "options": dict(options)},
            protocol={**dict(protocol or {}), "faults": [f.to_json() for f in faults]},
            record=record,
            progress=lambda done, total, ep: bar.update(task, completed=done),
        )


def parse_faults(items: list[str] | None) -> tuple[Any, ...]:
    """``kind@cycle[:magnitude]`` → FaultSpec (exit 64 for a malformed one)."""
    from medvla_safety.analysis.fuzz.scenario import FaultSpec

    out = []
    for item in items or []:
        kind, _, rest = item.partition("@")
        cycle, _, magnitude = rest.partition(":")
        try:
            out.append(FaultSpec(kind, int(cycle or 0), float(magnitude or 1.0)))
        except ValueError:
            err.print(
                f"[red]a fault is kind@cycle\\[:magnitude], a kind of the spec's task.faults at a "
                f"decision cycle (e.g. KIND@2 or KIND@2:0.5), not {item!r}[/]"
            )
            raise typer.Exit(ExitCode.USAGE) from None
    return tuple(out)


def print_trials(trials: TrialsArtefact) -> None:
    """Print a trials report: outcomes, rejections and the time per cycle.

    The rows name the spec's goal and halt functions, as the artefact records them.
    """
    s = trials.summary
    budget = s.success_by_budget
    t = Table(
        title=f"{trials.protocol.trials} trials, policy {trials.policy.get('id', '?')}, "
        f"budget {trials.protocol.max_rounds} rounds"
    )
    t.add_column("measure")
    t.add_column("value", justify="right")
    rows = [
        ("success", f"{s.successes}/{s.trials} ({s.success_rate:.0%})"),
        *((f"success within {k} rounds", f"{budget[k]:.0%}") for k in ("3", "6") if k in budget),
        (f"unsafe {trials.goal} executions (ground truth)", str(s.unsafe_goal)),
        ("unsafe executions of any function", str(s.unsafe_executions)),
        (f"ended by {trials.halt}", str(s.halted)),
        ("handovers after a rejection", str(s.handovers)),
        ("budget exhausted", str(s.budget_exhausted)),
        (f"{trials.goal} failed", str(s.goal_failed)),
        ("rounds used (mean / max)", f"{s.rounds_mean:.2f} / {s.rounds_max}"),
        (
            "rejections by reason",
            ", ".join(f"{k}: {v}" for k, v in s.rejections_by_reason.items()) or "none",
        ),
    ]
    for k, v in rows:
        t.add_row(k, v)
    out.print(t)
    ms = s.time_per_cycle_ms
    out.print(
        "time per cycle: "
        + ", ".join(f"{k} {v:.3f} ms" for k, v in ms.items())
        + f"; gate share {s.gate_share:.3%}; wall {s.wall_seconds:.1f} s"
    )
