"""``demo``: the main job on built-in defaults, composed from the other commands' functions."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from medvla_safety.errors import MedVLAError
from medvla_safety.outputs.cli.app import ExitCode, app, load_or_exit, out, write_json
from medvla_safety.outputs.cli.fuzz import print_fuzz
from medvla_safety.outputs.cli.mutate import print_mutation
from medvla_safety.outputs.cli.prove import print_proof
from medvla_safety.outputs.cli.simulate import print_trials, run_simulation
from medvla_safety.runtime.gate.halt import quiet_gate_log

__all__ = ["demo"]


@app.command()
def demo(
    output: Annotated[Path, typer.Option("--out", "-o", help="Where results go.")] = Path("out"),
    spec: Annotated[str, typer.Option(help="Spec file or id.")] = "electrode-implantation-v1",
    seed: Annotated[int, typer.Option(help="Seed for everything random.")] = 0,
    plant: Annotated[str, typer.Option(help="sim (MuJoCo) or fake (kinematic).")] = "sim",
    policy: Annotated[
        str | None,
        typer.Option(
            help="The proposer to run and fuzz (a registered id or package.module:Class). "
            "Default: the spec's task.expert."
        ),
    ] = None,
    trials: Annotated[int, typer.Option(help="Closed-loop trials.")] = 100,
    fuzz_budget: Annotated[str, typer.Option(help="State-fuzzing budget.")] = "20000",
    episodes: Annotated[int, typer.Option(help="Scenario-fuzzing episodes.")] = 8,
    mutation: Annotated[bool, typer.Option(help="Run the mutation analysis.")] = True,
    jobs: Annotated[int | None, typer.Option(help="Worker processes.")] = None,
    learned: Annotated[
        bool, typer.Option(help="Also train a small model and run it through the gate.")
    ] = True,
    threads: Annotated[
        int | None,
        typer.Option(
            min=1, help="torch CPU threads of the learned step (default: torch's default)."
        ),
    ] = None,
) -> None:
    """The main job on built-in defaults: prove, run the trials, fuzz, and write the report.

    1. prove the spec and write its certificate; 2. run the paper's closed-loop protocol
    (100 trials, 6 rounds) with the task's expert (the spec's ``task.expert``, or --policy)
    through the verified gate, recording an audit log and one trial's frames; 3. fuzz that
    proposer briefly (states and
    scenarios); 4. measure the spec's mutation score; 4b. train a small learned proposer and
    run it through the gate (--no-learned skips it; --threads 1 keeps its torch on one core
    of a shared machine); 5. write the GSN assurance case and the HTML and PDF report.
    """
    import os
    import time

    from medvla_safety.analysis.executor import LocalExecutor
    from medvla_safety.analysis.fuzz import Budget, run_fuzz
    from medvla_safety.analysis.mutate import run_mutation
    from medvla_safety.analysis.plugins import plant_factory

    started = time.perf_counter()
    loaded = load_or_exit(spec)
    expert = policy or loaded.task.expert
    if expert is None:
        out.print(
            f"[red]{loaded.id} names no task.expert, the proposer the demo runs:[/] pass "
            "--policy ID (medvla-safety proposers lists them) or declare task.expert in the spec",
        )
        raise typer.Exit(64)
    output.mkdir(parents=True, exist_ok=True)
    workers = jobs or (os.cpu_count() or 1)
    cert = _prove_step(output, loaded, seed)

    out.rule(f"2. {trials} closed-loop trials through the verified gate ({plant} plant)")
    audit = output / "audit.jsonl"
    if audit.exists():
        audit.unlink()
    trials_report = run_simulation(
        loaded,
        plant_factory(plant, {}, spec=loaded),
        expert,
        {},
        trials=trials,
        max_rounds=6,
        seed=seed,
        certificate=cert,
        audit=audit,
        protocol={"plant": plant, "plant_options": {}},
        record=output / "frames",
    )
    trials_artefact = trials_report.artefact()
    write_json(output / "trials.json", trials_artefact.model_dump(mode="json"))
    print_trials(trials_artefact)

    out.rule(f"3. fuzz {expert}")
    with quiet_gate_log():
        fuzz_report = run_fuzz(
            loaded,
            {"id": expert},
            budget=Budget.parse(fuzz_budget),
            seed=seed,
            plant={"kind": plant, "options": {}},
            episodes=episodes,
            executor=LocalExecutor(workers),
            workers=workers,
            out=output / "fuzz",
        )
    print_fuzz(fuzz_report.to_json())

    if mutation:
        out.rule("4. spec strength (mutation analysis)")
        from medvla_safety.runtime.spec.document import spec_document

        doc = spec_document(loaded)
        mreport = run_mutation(doc, executor=LocalExecutor(workers))
        mutation_artefact = mreport.artefact()
        write_json(output / "mutation.json", mutation_artefact.model_dump(mode="json"))
        print_mutation(mutation_artefact)

    if learned:
        out.rule("4b. a learned proposer: a small set, a ~1M-parameter model, through the gate")
        _learned_step(output, loaded, cert, seed=seed, plant=plant, threads=threads)

    _report_step(output, loaded, spec)
    out.print(f"[green]done[/] in {time.perf_counter() - started:.0f} s: results in {output}/")


def _prove_step(output: Path, loaded: Any, seed: int) -> Any:
    """Step 1: prove the spec, write its certificate and proof, and re-check it with cvc5."""
    from medvla_safety.analysis.prove import SolverOptions
    from medvla_safety.analysis.prove import prove as run_prove
    from medvla_safety.analysis.prove.certificate import Certificate

    out.rule(f"1. prove {loaded.id} {loaded.version}")
    report = run_prove(loaded, SolverOptions(seed=seed))
    print_proof(report, traces=False)
    cert = Certificate.from_report(report)
    cert.write(output / "certificate.json")
    write_json(output / "proof.json", report.to_json())
    if report.exit_code != 0:
        out.print("[red]the spec is not proved; the gate refuses it, so nothing more runs[/]")
        raise typer.Exit(report.exit_code)
    try:  # the second solver's re-check, for the assurance case (needs the certify extra)
        from medvla_safety.analysis.certify import certify
        from medvla_safety.analysis.certify.artefact import CertifyArtefact

        recheck = certify(cert, loaded)
        write_json(
            output / "certify.json",
            CertifyArtefact.from_result(recheck, cert).model_dump(mode="json"),
        )
        out.print(recheck.summary(), markup=False)
    except MedVLAError as exc:
        out.print(f"no cvc5 re-check: {exc}", markup=False)
    return cert


def _learned_step(
    output: Path, loaded: Any, cert: Any, *, seed: int, plant: str, threads: int | None
) -> None:
    """Step 4b, which a command plugin provides (the policy package's ``learned``)."""
    from medvla_safety.outputs.cli.plugins import demo_step

    learned_demo = demo_step("learned")
    if learned_demo is None:
        out.print(
            "[red]no learned step is installed (the policy package provides it); "
            "pass --no-learned[/]"
        )
        raise typer.Exit(ExitCode.FAILED)
    learned_demo(
        output, spec=loaded, certificate=cert, seed=seed, plant=plant, threads=threads,
        say=out.print,
    )  # fmt: skip


def _report_step(output: Path, loaded: Any, spec: str) -> None:
    """Step 5: the assurance case and the HTML and PDF report."""
    from medvla_safety.outputs.assurance import build_case
    from medvla_safety.outputs.assurance.gsn2x import dump_gsn2x
    from medvla_safety.outputs.report.cli import report_command

    out.rule("5. the assurance case and the safety report")
    case = build_case(loaded, output)
    (output / "assurance.gsn.yaml").write_text(dump_gsn2x(case), encoding="utf-8")
    out.print(
        f"assurance case: top goal {case.status(case.root).value} ({output}/assurance.gsn.yaml)"
    )
    try:
        html, pdf = report_command(output, output / "report", spec, ("html", "pdf"))
        out.print(f"report: {html} and {pdf}")
    except MedVLAError as exc:
        out.print(f"[red]report not written: {exc}[/]")
        raise typer.Exit(ExitCode.FAILED) from None
