"""``reproduce``'s end-to-end baselines: demonstrations, π0-style and OpenVLA-style, trials."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import typer

from medvla_policy.reproduce.steps import Clock, say_closed

__all__ = ["BASELINE_STEPS", "e2e_baselines", "steps_option"]

#: The documented runs of the end-to-end baselines (docs/benchmarks.md): optimiser steps of
#: batch 16 for each kind.
BASELINE_STEPS: Mapping[str, int] = {"pi0": 10_000, "openvla": 3_000}


def e2e_baselines(
    out: Path,
    spec: Any,
    certificate: Any,
    *,
    episodes: int = 400,
    steps: Mapping[str, int] = BASELINE_STEPS,
    batch_size: int = 16,
    max_minutes: float | None = None,
    trials: int = 100,
    seed: int = 0,
    threads: int = 1,
    clock: Clock | None = None,
    progress: bool = True,
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """The end-to-end baselines, as docs/baselines.md runs them from the CLI.

    Records the scripted expert's demonstrations (``demos``), trains each kind in ``steps``
    (``train-baseline``) and runs it through the trials protocol unshielded and shielded
    (``simulate --policy KIND [--shield]``), with those commands' own functions. Writes, under
    ``out``: ``demos/``, one checkpoint folder per kind (``pi0/``, ``openvla/``) and
    ``trials-KIND-no-shield.json`` / ``trials-KIND-shield.json``, which the report's
    closed-loop table reads (and ``benchmarks/e2e_baselines.py --summarize OUT --models OUT``).

    Args:
        out: The baselines' folder.
        spec: The loaded spec (with its ``shield:`` section).
        certificate: The proof certificate the gate is built from.
        episodes: Expert demonstration episodes (seeds 1000 on, apart from the trials').
        steps: Optimiser steps per kind (``pi0``, ``openvla``), the schedule's length.
        batch_size: Rows per step.
        max_minutes: Stop each training after this much wall time (None: run every step).
        trials: Trials of each run (6 rounds each, seeds ``seed``..).
        seed: Seeds the weights, the batch order and the trials' starts.
        threads: torch threads.
        clock: Records each step's wall time (``demos``, ``KIND-train``, ``KIND-no-shield``,
            ``KIND-shield``, each prefixed ``baselines-``).
        progress: Progress bars on the demonstrations and the training.
        say: Where progress lines go.

    Returns:
        Per kind: the training card's figures and each run's summary.

    Raises:
        ValueError: For an unknown kind, or a run the low-level ``simulate`` refuses.
    """
    from medvla_policy.e2e.cli import simulate_low_level
    from medvla_policy.e2e.demos import record_demos_with_progress
    from medvla_policy.e2e.train import train_baseline_with_progress
    from medvla_safety.outputs.cli.simulate import finish_trials

    clock = clock or Clock()
    figures: dict[str, Any] = {}
    demos = out / "demos"
    say(f"  {episodes} expert demonstrations at the control rate")
    with clock.step("baselines-demos"):
        recorded = record_demos_with_progress(episodes, demos, spec=spec, disable=not progress)
    say(f"  {recorded.steps} steps, outcomes {recorded.outcomes}")
    figures["demos"] = recorded.model_dump(include={"episodes", "steps", "outcomes", "seconds"})
    for kind, n in steps.items():
        cap = "" if max_minutes is None else f", at most {max_minutes:g} min"
        say(f"  {kind}-style: train {n} steps of batch {batch_size}{cap}")
        with clock.step(f"baselines-{kind}-train"):
            card = train_baseline_with_progress(
                kind,
                demos,
                out / kind,
                steps=n,
                max_seconds=None if max_minutes is None else 60.0 * max_minutes,
                batch_size=batch_size,
                seed=seed,
                threads=threads,
                disable=not progress,
            )
        t = card["training"]
        say(f"  {card['policy']} ({card['parameters']} parameters): {t['steps_done']} of "
            f"{t['steps_planned']} steps in {t['seconds']:.0f} s, loss {t['loss_first']:.3f} "
            f"-> {t['loss_last_tenth_mean']:.3f}")  # fmt: skip
        row: dict[str, Any] = {"parameters": card["parameters"], "training": t}
        for shield in (False, True):
            name = "shield" if shield else "no-shield"
            path = out / f"trials-{kind}-{name}.json"
            say(f"  {kind}-style {'shielded' if shield else 'unshielded'}, {trials} trials")
            runs: list[dict[str, Any]] = []

            def finish(artefact: Any, path: Path = path, runs: list[dict[str, Any]] = runs) -> int:
                runs.append(artefact.model_dump(mode="json")["summary"])
                return finish_trials(artefact, path, "table")

            with clock.step(f"baselines-{kind}-{name}"):
                code = simulate_low_level(
                    spec, certificate, kind, out / kind, shield=shield, trials=trials,
                    max_rounds=6, seed=seed, plant_options={}, faults=(), audit=None,
                    fmt="table", finish=finish,
                )  # fmt: skip
            if not runs:  # simulate refused the run (it said why)
                raise ValueError(f"the {kind} baseline's {name} trials did not run (exit {code})")
            say_closed(say, runs[0])
            if shield and runs[0]["unsafe_goal"]:
                say(f"  [red]{runs[0]['unsafe_goal']} unsafe insertions executed "
                    "through the shield: see the report[/]")  # fmt: skip
            row[name] = runs[0]
        figures[kind] = row
    return figures


def steps_option(value: str) -> dict[str, int]:
    """``pi0=10000,openvla=3000`` → the steps per baseline kind."""
    from medvla_policy.e2e.train import KINDS

    steps: dict[str, int] = {}
    for item in value.split(","):
        kind, sep, n = item.strip().partition("=")
        if not sep or kind not in KINDS or not n.strip().isdigit() or int(n) < 1:
            raise typer.BadParameter(
                f"expected KIND=STEPS[,KIND=STEPS] with KIND in {', '.join(KINDS)} and STEPS "
                f"at least 1, e.g. pi0=10000,openvla=3000; got {item.strip()!r}"
            )
        steps[kind] = int(n)
    return steps
