"""The end-to-end baselines' commands: ``demos``, ``train-baseline``, and low-level ``simulate``.

Importing this module imports typer only. :func:`register` mounts the commands on the
``medvla-safety`` app and registers :func:`simulate_low_level` as the runner of
``simulate --policy openvla|pi0``
(:func:`medvla_safety.outputs.cli.plugins.register_policy_runner`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from medvla_safety.outputs.evidence.learning import DemosCard
    from medvla_safety.runtime.trials import TrialsArtefact

__all__ = [
    "LOW_LEVEL_POLICIES",
    "demos_command",
    "low_level_faults",
    "record_demos_with_progress",
    "register",
    "simulate_low_level",
    "train_baseline_command",
    "train_baseline_with_progress",
]

#: ``--policy`` names that are low-level (end-to-end) policies, and their kinds.
LOW_LEVEL_POLICIES = {
    "openvla": "openvla",
    "openvla-style-v1": "openvla",
    "pi0": "pi0",
    "pi0-style-v1": "pi0",
}


def _bar(disable: bool) -> Any:
    from medvla_safety.outputs.cli.app import progress_bar

    return progress_bar("{task.fields[note]}", disable=disable)


def record_demos_with_progress(
    episodes: int, out: Path, *, disable: bool = False, **options: Any
) -> DemosCard:
    """:func:`medvla_policy.e2e.demos.record_demos` under a progress bar (``demos``, ``reproduce``).

    Args:
        episodes: Expert episodes to record.
        out: The demos folder.
        disable: No bar.
        **options: ``record_demos``'s other arguments (seed, image size, budget, spec).

    Returns:
        The demos folder's card.
    """
    from medvla_policy.e2e.demos import record_demos

    with _bar(disable) as bar:
        task = bar.add_task("episodes", total=episodes, note="")
        card = record_demos(
            episodes,
            out,
            progress=lambda done, total: bar.update(task, completed=done),
            **options,
        )
    return card


def train_baseline_with_progress(
    kind: str, demos: Path, out: Path, *, steps: int, disable: bool = False, **options: Any
) -> dict[str, Any]:
    """:func:`medvla_policy.e2e.train.train_baseline` under a progress bar with the loss.

    Used by ``train-baseline`` and ``reproduce``.

    Args:
        kind: ``openvla`` or ``pi0``.
        demos: A demos folder.
        out: The checkpoint folder.
        steps: Optimiser steps.
        disable: No bar.
        **options: ``train_baseline``'s other arguments (time cap, batch size, LR, seed,
            threads, resume).

    Returns:
        The checkpoint's card.
    """
    from medvla_policy.e2e.train import train_baseline

    with _bar(disable) as bar:
        task = bar.add_task(f"training {kind}", total=steps, note="")

        def progress(done: int, total: int, loss: float) -> None:
            bar.update(task, completed=done, note=f"loss {loss:.4f}")

        card: dict[str, Any] = train_baseline(
            kind, demos, out, steps=steps, progress=progress, **options
        )
    return card


def demos_command(
    episodes: Annotated[int, typer.Option(help="Expert episodes to record.")] = 100,
    out: Annotated[Path, typer.Option("--out", "-o", help="The demos folder.")] = Path("out/demos"),
    seed: Annotated[
        int, typer.Option(help="Episode i starts from seed + i (simulate's trial i at --seed).")
    ] = 1000,
    image_size: Annotated[int, typer.Option(help="Side of the saved views (pixels).")] = 112,
    max_rounds: Annotated[int, typer.Option(help="Time budget, in decision rounds.")] = 6,
    spec: Annotated[str, typer.Option(help="Spec file or id.")] = "electrode-implantation-v1",
) -> None:
    """Record the scripted expert's episodes as low-level commands (a datasets dataset)."""
    try:
        card = record_demos_with_progress(
            episodes, out, seed=seed, image_size=image_size, max_rounds=max_rounds, spec=spec
        )
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(64) from None
    typer.echo(
        f"wrote {card.steps} steps of {episodes} episodes to {out} "
        f"(outcomes {card.outcomes}, {card.seconds} s)"
    )


def train_baseline_command(
    kind: Annotated[str, typer.Option(help="openvla or pi0.")],
    demos: Annotated[Path, typer.Option(help="A demos folder (medvla-safety demos).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The checkpoint folder.")],
    steps: Annotated[int, typer.Option(help="Optimiser steps (the LR schedule's length).")] = 2000,
    max_minutes: Annotated[
        float | None, typer.Option(help="Stop after this much wall time.")
    ] = None,
    batch_size: Annotated[int, typer.Option(help="Rows per step.")] = 16,
    lr: Annotated[float | None, typer.Option(help="Peak learning rate.")] = None,
    seed: Annotated[int, typer.Option(help="Seeds weights and batch order.")] = 0,
    threads: Annotated[int, typer.Option(help="torch threads (keep 1 on a shared box).")] = 1,
    resume: Annotated[
        bool,
        typer.Option(
            help="Continue the run checkpointed in --out (stopped by --max-minutes) on the same "
            "schedule; --max-minutes then bounds this chunk."
        ),
    ] = False,
) -> None:
    """Train an end-to-end baseline (OpenVLA-style or π0-style) on expert demonstrations."""
    from medvla_policy.e2e.train import KINDS

    if kind not in KINDS:
        typer.echo(f"error: --kind must be one of {', '.join(KINDS)}, not {kind!r}", err=True)
        raise typer.Exit(64)
    try:
        card = train_baseline_with_progress(
            kind,
            demos,
            out,
            steps=steps,
            max_seconds=None if max_minutes is None else max_minutes * 60.0,
            batch_size=batch_size,
            lr=lr,
            seed=seed,
            threads=threads,
            resume=resume,
        )
    except (FileNotFoundError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(64) from None
    t = card["training"]
    typer.echo(
        f"trained {card['policy']} ({card['parameters']} parameters): {t['steps_done']} steps, "
        f"{t['epochs']} epochs in {t['seconds']} s; loss {t['loss_first']:.4f} -> "
        f"{t['loss_last_tenth_mean']:.4f}; checkpoint {out}"
    )
    if t["stopped_early"]:
        typer.echo("stopped early: continue with the same arguments and --resume")
    typer.echo(f"run it with: medvla-safety simulate --policy {kind} --model {out} [--shield]")


def simulate_low_level(
    spec: Any,
    certificate: Any,
    policy: str,
    model: Path | None,
    *,
    shield: bool,
    trials: int,
    max_rounds: int,
    seed: int,
    plant_options: dict[str, Any],
    faults: tuple[Any, ...],
    audit: Path | None,
    fmt: str,
    finish: Callable[[TrialsArtefact], int],
) -> int:
    """``simulate`` for a low-level policy; returns ``finish(artefact)``, the exit code.

    ``finish`` is ``simulate``'s own: it writes and prints the trials' artefact and gives 1 when
    anything unsafe executed.
    """
    from medvla_policy.e2e.run import run_low_level_trials
    from medvla_policy.e2e.train import load_policy
    from medvla_safety.errors import MedVLAError
    from medvla_safety.runtime.gate import quiet_gate_log
    from medvla_safety.runtime.shield.map import ShieldError, load_shield
    from medvla_safety.runtime.trials import default_gate
    from medvla_sim.config import EpisodeConfig
    from medvla_sim.control import ACTION_NAMES, ContinuousPlant

    kind = LOW_LEVEL_POLICIES[policy]
    if model is None or not Path(model).is_dir():
        typer.echo(
            f"error: --policy {policy} needs --model DIR (train-baseline's output)", err=True
        )
        return 64
    try:
        mapping = load_shield(spec)
        if mapping.command != ACTION_NAMES:
            raise ShieldError(
                f"spec {spec.id}'s shield reads commands {list(mapping.command)}, but the "
                f"low-level plant's commands are {list(ACTION_NAMES)}: no command could be "
                "judged as what it does"
            )
        schedule = low_level_faults(spec, faults)
        config = EpisodeConfig(**plant_options, faults=schedule)
        load_policy(kind, model).close()
    except (MedVLAError, TypeError, ValueError, OSError) as exc:
        typer.echo(f"error: {exc}", err=True)
        return 64
    with _bar(fmt == "json") as bar, quiet_gate_log():
        task = bar.add_task("trials", total=trials, note="shielded" if shield else "unshielded")
        report = run_low_level_trials(
            spec,
            make_plant=lambda: ContinuousPlant(config),
            make_policy=lambda: load_policy(kind, model),
            make_gate=default_gate(spec, certificate, audit),
            shield=mapping,
            shielded=shield,
            trials=trials,
            max_rounds=max_rounds,
            seed=seed,
            policy={"id": policy, "options": {"model_path": str(model), "shield": shield}},
            protocol={
                "plant": "sim",
                "plant_options": plant_options,
                "faults": [f.to_json() for f in faults],
            },
            progress=lambda done, total, ep: bar.update(task, completed=done),
        )
    return finish(report.artefact())


def low_level_faults(spec: Any, faults: tuple[Any, ...]) -> Any:
    """The sim's fault schedule for ``simulate --fault`` entries, timed in decision rounds.

    The same vocabulary as function-level ``simulate`` (the spec's ``task.faults``, mapped by
    :class:`medvla_sim.fuzzing.SimPlantFactory`); :class:`medvla_sim.control.ContinuousPlant`
    retimes it in control steps.

    Raises:
        MedVLAError: For a fault kind the spec's task does not declare.
    """
    from medvla_safety.errors import MedVLAError, did_you_mean
    from medvla_sim.faults import FaultSchedule
    from medvla_sim.fuzzing import SimPlantFactory

    known = spec.task.faults
    for f in faults:
        if f.kind not in known:
            hint = did_you_mean(f.kind, known) or f"known: {', '.join(sorted(known))}"
            raise MedVLAError(f"spec {spec.id} has no fault {f.kind!r} ({hint})")
    mapper = SimPlantFactory()
    return FaultSchedule(tuple(mapper.fault(f) for f in faults))


def register(app: typer.Typer) -> None:
    """Mount ``demos`` and ``train-baseline`` on ``app``; run ``simulate`` for these policies."""
    from medvla_safety.outputs.cli.plugins import register_policy_runner

    app.command("demos")(demos_command)
    app.command("train-baseline")(train_baseline_command)
    register_policy_runner(LOW_LEVEL_POLICIES, simulate_low_level)
