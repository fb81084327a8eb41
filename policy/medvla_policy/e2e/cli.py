"""The end-to-end baselines' commands: ``demos``, ``train-baseline``, and low-level ``simulate``.

Only the commands live here; what they call is where its name says (the progress-bar runs in
:mod:`~medvla_policy.e2e.demos` and :mod:`~medvla_policy.e2e.train`, the fault schedule in
:mod:`~medvla_policy.e2e.faults`, the trials in the kernel's
:mod:`~medvla_safety.runtime.shield.trials`). Importing this module imports typer only.
:func:`register` mounts the commands on the ``medvla-safety`` app and registers
:func:`simulate_low_level` as the runner of ``simulate --policy openvla|pi0``
(:func:`medvla_safety.outputs.cli.plugins.register_policy_runner`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from medvla_safety.runtime.trials import TrialsArtefact

__all__ = [
    "LOW_LEVEL_POLICIES",
    "demos_command",
    "register",
    "simulate_low_level",
    "train_baseline_command",
]

#: ``--policy`` names that are low-level (end-to-end) policies, and their kinds.
LOW_LEVEL_POLICIES = {
    "openvla": "openvla",
    "openvla-style-v1": "openvla",
    "pi0": "pi0",
    "pi0-style-v1": "pi0",
}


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
    from medvla_policy.e2e.demos import record_demos_with_progress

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
    from medvla_policy.e2e.train import KINDS, train_baseline_with_progress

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
    from medvla_policy.e2e.base import INSTRUCTION, progress_bar
    from medvla_policy.e2e.faults import low_level_faults
    from medvla_policy.e2e.train import load_policy
    from medvla_safety.errors import MedVLAError
    from medvla_safety.runtime.gate import quiet_gate_log
    from medvla_safety.runtime.shield.map import ShieldError, load_shield
    from medvla_safety.runtime.shield.trials import run_low_level_trials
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
    with progress_bar(fmt == "json") as bar, quiet_gate_log():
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
            instruction=INSTRUCTION,  # what the baselines were trained with
        )
    return finish(report.artefact())


def register(app: typer.Typer) -> None:
    """Mount ``demos`` and ``train-baseline`` on ``app``; run ``simulate`` for these policies."""
    from medvla_safety.outputs.cli.plugins import register_policy_runner

    app.command("demos")(demos_command)
    app.command("train-baseline")(train_baseline_command)
    register_policy_runner(LOW_LEVEL_POLICIES, simulate_low_level)
