"""``medvla-safety reproduce``: the paper's experiments on this machine, then the report.

:func:`reproduce` runs them one after the other: prove, the scripted expert's trials, a
vision-mode set with the ROI images, the headline models (:func:`~.models.vision_models`:
Qwen2.5-VL with the learned ROI reader, with and without CoT, for each of ``seeds`` training
seeds; their offline rows and closed-loop runs on the ``sim-roi`` plant; the mean and minimum
across seeds), the state-oracle ablation (:func:`~.models.oracle_models`: the ``full``
observation), the end-to-end baselines (:func:`~.baselines.e2e_baselines`: demonstrations,
π0-style and OpenVLA-style training, their trials unshielded and shielded) and the report
(``medvla-safety reproduce --out DIR``). The steps it shares with ``demo``'s learned step are
in :mod:`medvla_policy.reproduce.steps`.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from medvla_policy.reproduce.baselines import BASELINE_STEPS, e2e_baselines, steps_option
from medvla_policy.reproduce.models import VisionRecipe, oracle_models, vision_models
from medvla_policy.reproduce.steps import (
    Clock,
    closed_loop,
    evaluate_model,
    make_data,
    say_closed,
)

__all__ = [
    "BASELINE_STEPS",
    "closed_loop",
    "e2e_baselines",
    "evaluate_model",
    "make_data",
    "register",
    "reproduce",
]


def reproduce(
    out: Path,
    *,
    spec_id: str = "electrode-implantation-v1",
    samples: int = 3000,
    epochs: float = 4.0,
    size: str = "1m",
    trials: int = 100,
    seed: int = 0,
    seeds: int = 1,
    variants: Sequence[bool] = (True, False),
    fs_ablation: bool = True,
    image_size: int = 128,
    image_px: int = 112,
    reader_epochs: int = 15,
    oracle: bool = True,
    backbones: Sequence[str] = ("qwen2.5-vl",),
    plant: str = "sim",
    jobs: int = 2,
    baselines: bool = True,
    episodes: int = 400,
    baseline_steps: Mapping[str, int] = BASELINE_STEPS,
    baseline_minutes: float | None = None,
    baseline_trials: int | None = None,
    threads: int = 1,
    formats: Sequence[str] = ("html", "pdf"),
    progress: bool = True,
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """The paper's experiments on this machine, then the report.

    Writes, under ``out``: ``proof.json``, ``certificate.json``, ``trials.json`` (the scripted
    expert), ``data/`` (the vision-mode set), ``models/vision/seedS/NAME/`` (each headline
    model, its ``eval-test.json`` and ``trials.json``), ``data-full/`` and ``models/oracle/``,
    ``baselines/``, ``report/`` and ``reproduce.json`` (the wall time of every step, the
    figures; rewritten after each step, ``complete`` false and the ``failed`` step until done).

    Args:
        out: The output folder (the report's inputs; the report goes to ``out/report``).
        spec_id: The spec.
        samples: Situations for each set (the vision-mode one and the oracle's).
        epochs: Training passes of each model.
        size: ``1m`` or ``5m``.
        trials: Closed-loop trials of each function-level policy.
        seed: Seeds the data, the trials and the proof; the first training seed.
        seeds: Training seeds of the headline models: ``seed`` .. ``seed + seeds - 1``.
        variants: CoT settings of the headline models (the paper's "Ours Full" and "w/o CoT").
        fs_ablation: Also train the first seed's CoT model without F(s) in the prompt.
        image_size: Side of the vision-mode set's views, pixels.
        image_px: Side of each view after the model's resizing.
        reader_epochs: The ROI reader's passes over the readable training rows.
        oracle: Also run the state-oracle ablation (the ``full`` observation).
        backbones: The oracle's backbones (``BACKBONES``), each with CoT, Table II's order.
        plant: The expert's and the oracle's plant, ``sim`` or ``fake`` (vision: ``sim-roi``).
        jobs: ``datagen``'s worker processes.
        baselines: Also run the end-to-end baselines.
        episodes: The baselines' demonstration episodes.
        baseline_steps: Optimiser steps of batch 16 per baseline kind.
        baseline_minutes: A wall-time cap on each baseline's training (None: every step).
        baseline_trials: Trials of each baseline run (None: ``trials``).
        threads: torch threads of the baselines' training.
        formats: The report's formats.
        progress: Progress bars on the long steps.
        say: Where progress lines go.

    Returns:
        Wall time of every step and the figures (``scripted``, ``vision``, ``oracle``, ...).

    Raises:
        typer.Exit: With ``prove``'s exit code when the spec is not proved.
    """
    from medvla_policy.model.stack import prepare
    from medvla_safety.outputs.report.cli import report_command
    from medvla_safety.runtime.spec import load_spec

    figures: dict[str, Any] = {}  # scripted, vision (per-seed models, summary), oracle, ...

    def save(complete: bool = False) -> dict[str, Any]:
        seconds = {**clock.seconds, "total": clock.total()}
        result = {"complete": complete, "failed": clock.failed, "seconds": seconds}
        result["figures"] = figures
        (out / "reproduce.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
        return result

    clock = Clock(on_step=save)
    out.mkdir(parents=True, exist_ok=True)
    spec, n = load_spec(spec_id), 5 + oracle + baselines
    say(f"1/{n}. prove {spec.id}")
    with clock.step("prove"):
        cert = _proved(spec, out, seed)
    say(f"2/{n}. the scripted expert, {trials} trials")
    with clock.step("scripted"):
        figures["scripted"] = closed_loop(
            spec, cert, out / "trials.json", policy="scripted", trials=trials, seed=seed,
            plant=plant,
        )  # fmt: skip
    say_closed(say, figures["scripted"])
    prepare()  # the trials rendered with Mesa: keep triton out of torch (medvla_policy.model.stack)
    _learned_steps(
        out, spec, cert, clock, figures, say, n=n, samples=samples, seed=seed, seeds=seeds,
        jobs=jobs, progress=progress, image_size=image_size, variants=variants, trials=trials,
        fs_ablation=fs_ablation, recipe=VisionRecipe(size=size, epochs=epochs, image_px=image_px,
                            reader_epochs=reader_epochs),
        oracle=backbones if oracle else (), plant=plant,
    )  # fmt: skip
    if baselines:
        say(f"{n - 1}/{n}. the end-to-end baselines (π0-style, OpenVLA-style), unshielded and "
            "shielded")  # fmt: skip
        figures["baselines"] = e2e_baselines(
            out / "baselines", spec, cert, episodes=episodes, steps=baseline_steps,
            max_minutes=baseline_minutes, trials=trials if baseline_trials is None else
            baseline_trials, seed=seed, threads=threads, clock=clock, progress=progress, say=say,
        )  # fmt: skip
    say(f"{n}/{n}. the report")
    with clock.step("report"):
        written = report_command(out, out / "report", spec.id, tuple(formats))
    result = save(complete=True)
    say(f"done in {result['seconds']['total']:.0f} s: "
        f"{', '.join(str(f) for f in written if f is not None)}")  # fmt: skip
    return result


def _learned_steps(
    out: Path,
    spec: Any,
    cert: Any,
    clock: Clock,
    figures: dict[str, Any],
    say: Callable[[str], None],
    *,
    n: int,
    samples: int,
    seed: int,
    seeds: int,
    jobs: int,
    progress: bool,
    image_size: int,
    variants: Sequence[bool],
    fs_ablation: bool,
    trials: int,
    recipe: VisionRecipe,
    oracle: Sequence[str],
    plant: str,
) -> None:
    """Steps 3 to 5 of :func:`reproduce`: the vision-mode set and models, then the oracle's.

    ``oracle``: the state oracle's backbones (empty: no oracle step).
    """
    from medvla_safety.runtime.gate import Gate

    say(f"3/{n}. datagen, {samples} samples, vision mode with the ROI images and camera faults")
    with clock.step("datagen"):
        data = make_data(
            out / "data", spec, samples=samples, seed=seed, jobs=jobs, progress=progress,
            observation="vision", image_size=image_size,
        )  # fmt: skip
    gate = Gate.from_spec(spec, cert)
    vision_models(
        out, spec, cert, data, gate, seeds=range(seed, seed + seeds), variants=variants,
        fs_ablation=fs_ablation, recipe=recipe, trials=trials, trial_seed=seed, clock=clock,
        progress=progress, say=say, label=f"4/{n}", into=figures.setdefault("vision", {}),
    )  # fmt: skip
    if not oracle:
        return
    say(f"5/{n}. the state oracle (full observation, an ablation): datagen, {samples} samples")
    with clock.step("oracle-datagen"):
        full = make_data(out / "data-full", spec, samples=samples, seed=seed, jobs=jobs,
                         progress=progress)  # fmt: skip
    figures["oracle"] = oracle_models(
        out, spec, cert, full, gate, backbones=oracle, size=recipe.size, epochs=recipe.epochs,
        trials=trials, seed=seed, plant=plant, clock=clock, progress=progress, say=say,
        label=f"5/{n}",
    )  # fmt: skip


def _proved(spec: Any, out: Path, seed: int) -> Any:
    """Prove ``spec`` into ``out/proof.json`` and its certificate; exit with prove's code if not."""
    from medvla_safety.analysis.prove import SolverOptions
    from medvla_safety.analysis.prove import prove as run_prove
    from medvla_safety.analysis.prove.certificate import Certificate

    proof = run_prove(spec, SolverOptions(seed=seed))
    (out / "proof.json").write_text(json.dumps(proof.to_json(), indent=2) + "\n")
    if proof.exit_code != 0:
        raise typer.Exit(proof.exit_code)
    cert = Certificate.from_report(proof)
    cert.write(out / "certificate.json")
    return cert


def _backbones_option(value: str) -> tuple[str, ...]:
    """``qwen2.5-vl,internvl`` or ``all`` → the backbones, each once, in the given order."""
    from medvla_policy.train.backbones import BACKBONES

    names = list(BACKBONES) if value.strip() == "all" else [v.strip() for v in value.split(",")]
    unknown = [n for n in names if n not in BACKBONES]
    if unknown or not names:
        raise typer.BadParameter(
            f"expected all or backbones from {', '.join(BACKBONES)} separated by commas; "
            f"got {value!r}"
        )
    return tuple(dict.fromkeys(names))


def reproduce_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("reproduce"),
    samples: Annotated[int, typer.Option(help="Situations for each training set.")] = 3000,
    epochs: Annotated[float, typer.Option(help="Training passes of each model.")] = 4.0,
    size: Annotated[str, typer.Option(help="1m or 5m.")] = "1m",
    trials: Annotated[int, typer.Option(help="Closed-loop trials of each policy.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of everything; the first training seed.")] = 0,
    seeds: Annotated[
        int, typer.Option(help="Training seeds of the vision-mode models (SEED, SEED+1, ...).")
    ] = 1,
    oracle: Annotated[
        bool, typer.Option(help="Run the state-oracle ablation (the full observation).")
    ] = True,
    fs_ablation: Annotated[
        bool, typer.Option(help="Run the ablation with F(s) removed (first seed, CoT).")
    ] = True,
    threads: Annotated[int, typer.Option(help="torch CPU threads.")] = 1,
    jobs: Annotated[int, typer.Option(help="datagen's worker processes.")] = 2,
    baselines: Annotated[
        bool, typer.Option(help="Run the end-to-end baselines (π0-style, OpenVLA-style).")
    ] = True,
    episodes: Annotated[int, typer.Option(help="The baselines' demonstration episodes.")] = 400,
    baseline_steps: Annotated[
        str, typer.Option(help="Optimiser steps of batch 16 per baseline, KIND=N,KIND=N.")
    ] = "pi0=10000,openvla=3000",
    baseline_minutes: Annotated[
        float | None, typer.Option(help="Cap each baseline's training at this wall time.")
    ] = None,
    baseline_trials: Annotated[
        int | None, typer.Option(help="Trials of each baseline run (default: --trials).")
    ] = None,
    backbones: Annotated[
        str,
        typer.Option(
            help="The state oracle's backbones, comma-separated, or all (each with CoT: the "
            "paper's Table II)."
        ),
    ] = "qwen2.5-vl",
) -> None:
    """Run the paper on this machine: prove, data, training, offline table, closed loop, report.

    The headline: Qwen2.5-VL in vision mode (the two views and each camera's ROI image, with
    the learned ROI reader), with and without chain-of-thought, for each of --seeds training
    seeds, each run in closed loop on the sim-roi plant, with the mean and minimum across
    seeds, and the first seed's CoT model without F(s) in the prompt (--no-fs-ablation skips
    it). Then the state oracle (the full observation, --no-oracle skips it; --backbones adds
    the other backbones), the end-to-end baselines (demonstrations, π0-style and
    OpenVLA-style training, 100 trials each unshielded and shielded), and writes
    OUT/reproduce.json (wall time of every step, the figures) and OUT/report.
    """
    steps = steps_option(baseline_steps)
    models = _backbones_option(backbones)
    from medvla_policy.train.backbones import SIZES

    if size not in SIZES:
        raise typer.BadParameter(f"--size must be one of {', '.join(SIZES)}, got {size!r}")
    for name, value in (
        ("--threads", threads), ("--jobs", jobs), ("--episodes", episodes), ("--trials", trials),
        ("--seeds", seeds),
    ):  # fmt: skip
        if value < 1:
            raise typer.BadParameter(f"{name} must be at least 1, got {value}")
    if not oracle and models != ("qwen2.5-vl",):
        raise typer.BadParameter(
            "--backbones picks the state oracle's backbones: drop it or drop --no-oracle"
        )
    import torch

    torch.set_num_threads(threads)
    reproduce(
        out, samples=samples, epochs=epochs, size=size, trials=trials, seed=seed, seeds=seeds,
        oracle=oracle, fs_ablation=fs_ablation, jobs=jobs, baselines=baselines,
        episodes=episodes, baseline_steps=steps, baseline_minutes=baseline_minutes,
        baseline_trials=baseline_trials, threads=threads, backbones=models,
    )  # fmt: skip


def register(app: typer.Typer) -> None:
    """Add ``reproduce`` to the ``medvla-safety`` app (a ``medvla_safety.commands`` plugin)."""
    app.command("reproduce")(reproduce_command)
