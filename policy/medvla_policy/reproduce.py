"""``medvla-safety reproduce``: the paper's experiments on this machine, then the report.

The steps it shares with ``demo``'s learned step (:mod:`medvla_policy.learned_demo`): the data
(:func:`make_data`), training, the offline evaluation (:func:`evaluate_model`) and the closed
loop (:func:`closed_loop`).

:func:`reproduce` runs the paper's experiments on this machine: prove, the scripted expert's
100 trials, a full-size set, the models with and without CoT, their offline rows, their
closed-loop runs, the end-to-end baselines (:func:`e2e_baselines`: demonstrations, π0-style
and OpenVLA-style training, their trials unshielded and shielded) and the report
(``medvla-safety reproduce --out DIR``).
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = [
    "BASELINE_STEPS",
    "closed_loop",
    "e2e_baselines",
    "evaluate_model",
    "make_data",
    "register",
    "reproduce",
]

#: The documented runs of the end-to-end baselines (docs/benchmarks.md): optimiser steps of
#: batch 16 for each kind.
BASELINE_STEPS: Mapping[str, int] = {"pi0": 10_000, "openvla": 3_000}


class _Clock:
    """Wall time of each named step of a run (``reproduce.json``'s ``seconds``).

    ``on_step`` is called after each step, finished or failed (``reproduce`` saves its
    progress there, so a run stopped part way keeps the times of the steps it ran).
    """

    def __init__(self, on_step: Callable[[], object] | None = None) -> None:
        self.started = time.perf_counter()
        self.seconds: dict[str, float] = {}
        self.failed: str | None = None
        self.on_step = on_step

    @contextlib.contextmanager
    def step(self, name: str) -> Iterator[None]:
        """Time the block as step ``name``."""
        t = time.perf_counter()
        try:
            yield
        except BaseException:
            self.failed = name
            raise
        finally:
            self.seconds[name] = time.perf_counter() - t
            if self.on_step is not None:
                self.on_step()

    def total(self) -> float:
        """Seconds since the run started."""
        return time.perf_counter() - self.started


def make_data(
    out: Path, spec: Any, *, samples: int, seed: int, jobs: int = 2, progress: bool = False
) -> Path:
    """A ``datagen`` set (full observation, compact prompt, 64 px views) in ``out``.

    ``progress`` shows a bar per stage, as ``medvla-safety datagen`` does.
    """
    from medvla_policy.data.pipeline import DatagenConfig, generate
    from medvla_safety.analysis.executor import LocalExecutor
    from medvla_safety.outputs.cli.app import progress_bar

    config = DatagenConfig(spec=spec.id, samples=samples, out=str(out), seed=seed, image_size=64)
    bars: dict[str, Any] = {}
    with progress_bar(disable=not progress, transient=False) as bar:

        def update(stage: str, done: int, total: int) -> None:
            if stage not in bars:
                bars[stage] = bar.add_task(stage, total=total)
            bar.update(bars[stage], completed=done, total=total)

        generate(config, executor=LocalExecutor(jobs), progress=update, overwrite=True)
    return out


def evaluate_model(model: Path, data: Path, gate: Any, out: Path) -> dict[str, Any]:
    """Evaluate a model folder on the test split (constraint off); write ``out``."""
    from medvla_policy.evaluate import evaluation_report
    from medvla_policy.train.data import load_split as _load_split
    from medvla_safety.analysis.plugins import create_proposer

    options = {"model_path": str(model), "constraint": "off", "device": "cpu"}
    report = evaluation_report(
        create_proposer("vlm", **options),
        _load_split(data, "test"),
        gate,
        policy={"id": "vlm", "options": options},
        data={"path": str(data), "split": "test"},
        model=model,
        out=out,
    )
    return report.model_dump(mode="json")


def closed_loop(
    spec: Any,
    certificate: Any,
    out: Path,
    *,
    policy: str = "vlm",
    options: dict[str, Any] | None = None,
    trials: int = 100,
    seed: int = 0,
    plant: str = "sim",
) -> dict[str, Any]:
    """The paper's protocol (``trials`` trials, 6 rounds) through the gate; writes ``out``.

    Runs ``simulate``'s own trials loop (:func:`medvla_safety.outputs.cli.simulate.run_simulation`,
    with its progress bar).
    """
    from medvla_safety.analysis.plugins import plant_factory
    from medvla_safety.outputs.cli.simulate import run_simulation

    report = run_simulation(
        spec,
        plant_factory(plant, {}),
        policy,
        dict(options or {}),
        trials=trials,
        max_rounds=6,
        seed=seed,
        certificate=certificate,
        audit=None,
        protocol={"plant": plant, "plant_options": {}},
    )
    data = report.to_json()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=2, default=str) + "\n", encoding="utf-8")
    return dict(data["summary"])


def _say_offline(say: Callable[[str], None], m: dict[str, Any]) -> None:
    rejected, unsafe = m["gate_rejection_rate"], m["unsafe_proposals"]
    say(f"  offline: EM {m['exact_match']:.1%}, macro-F1 {m['macro_f1']:.3f}, gate would "
        f"reject {rejected:.1%}, unsafe INSERT proposals {unsafe}")  # fmt: skip


def _say_closed(say: Callable[[str], None], s: dict[str, Any]) -> None:
    at3, rejections = s["success_by_budget"].get("3", 0.0), sum(s["rejections_by_reason"].values())
    say(f"  closed loop, {s['trials']} trials: success {s['success_rate']:.0%} at 6 rounds, "
        f"{at3:.0%} at 3; unsafe insertions {s['unsafe_goal']}; gate rejections "
        f"{rejections}")  # fmt: skip


def _train(
    data: Path, out: Path, say: Callable[[str], None], progress: bool = False, **kw: Any
) -> Path:
    from medvla_policy.train.run import TrainConfig, train

    config = TrainConfig(data=str(data), out=str(out), **kw)
    result = train(config, overwrite=True, progress=progress)
    t = result.manifest.train
    say(f"  {result.manifest.summary()}: {t.steps} steps in {t.seconds:.0f} s, "
        f"loss {t.first_loss or 0.0:.2f} -> {t.final_loss or 0.0:.2f}")  # fmt: skip
    return result.path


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
    clock: _Clock | None = None,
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

    clock = clock or _Clock()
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
            _say_closed(say, runs[0])
            if shield and runs[0]["unsafe_goal"]:
                say(f"  [red]{runs[0]['unsafe_goal']} unsafe insertions executed "
                    "through the shield: see the report[/]")  # fmt: skip
            row[name] = runs[0]
        figures[kind] = row
    return figures


def reproduce(
    out: Path,
    *,
    spec_id: str = "electrode-implantation-v1",
    samples: int = 4000,
    epochs: float = 3.0,
    size: str = "1m",
    trials: int = 100,
    seed: int = 0,
    variants: Sequence[bool] = (True, False),
    backbones: Sequence[str] = ("qwen2.5-vl",),
    plant: str = "sim",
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
    expert), ``data/``, ``models/NAME/`` (each model with its ``eval-test.json`` and
    ``trials.json``), ``baselines/`` (:func:`e2e_baselines`), ``report/`` and
    ``reproduce.json`` (the wall time of every step, the figures; rewritten after each step,
    with ``complete`` false and the ``failed`` step, if any, until the run has finished).

    Args:
        out: The output folder (the report's inputs; the report goes to ``out/report``).
        spec_id: The spec.
        samples: Situations for the set.
        epochs: Training passes of each model.
        size: ``1m`` or ``5m``.
        trials: Closed-loop trials of each function-level policy.
        seed: Seeds everything.
        variants: CoT settings to train (the paper's "Ours Full" and "w/o CoT") for
            Qwen2.5-VL, the paper's main model.
        backbones: The backbones to train (``medvla_policy.train.backbones.BACKBONES``), in the
            order of the run: Qwen2.5-VL with every ``variants`` setting, the others with CoT
            (the paper's Table II compares backbones with CoT).
        plant: The function-level trials' plant, ``sim`` or ``fake`` (the baselines always
            run in the MuJoCo plant: they act on its images).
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
        Wall time of every step and the figures.

    Raises:
        typer.Exit: With ``prove``'s exit code when the spec is not proved.
    """
    from medvla_policy.model.stack import prepare
    from medvla_safety.outputs.report.cli import report_command
    from medvla_safety.runtime.gate import Gate
    from medvla_safety.runtime.spec import load_spec

    figures: dict[str, Any] = {}

    def save(complete: bool = False) -> dict[str, Any]:
        seconds = {**clock.seconds, "total": clock.total()}
        result = {"complete": complete, "failed": clock.failed, "seconds": seconds}
        result["figures"] = figures
        (out / "reproduce.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
        return result

    clock = _Clock(on_step=save)
    out.mkdir(parents=True, exist_ok=True)
    spec = load_spec(spec_id)
    steps = 6 if baselines else 5
    say(f"1/{steps}. prove {spec.id}")
    with clock.step("prove"):
        cert = _proved(spec, out, seed)
    say(f"2/{steps}. the scripted expert, {trials} trials")
    with clock.step("scripted"):
        figures["scripted"] = closed_loop(
            spec, cert, out / "trials.json", policy="scripted", trials=trials, seed=seed,
            plant=plant,
        )  # fmt: skip
    _say_closed(say, figures["scripted"])
    prepare()  # the trials rendered with Mesa: keep triton out of torch (medvla_policy.model.stack)
    say(f"3/{steps}. datagen, {samples} samples")
    with clock.step("datagen"):
        data = make_data(out / "data", spec, samples=samples, seed=seed, progress=progress)
    gate = Gate.from_spec(spec, cert)
    _trained_models(
        out, spec, cert, data, gate, clock, figures, say, backbones=backbones,
        variants=variants, size=size, epochs=epochs, trials=trials, seed=seed, plant=plant,
        progress=progress, steps=steps,
    )  # fmt: skip
    if baselines:
        say(f"5/{steps}. the end-to-end baselines (π0-style, OpenVLA-style), unshielded and "
            "shielded")  # fmt: skip
        figures["baselines"] = e2e_baselines(
            out / "baselines", spec, cert, episodes=episodes, steps=baseline_steps,
            max_minutes=baseline_minutes, trials=trials if baseline_trials is None else
            baseline_trials, seed=seed, threads=threads, clock=clock, progress=progress, say=say,
        )  # fmt: skip
    say(f"{steps}/{steps}. the report")
    with clock.step("report"):
        written = report_command(out, out / "report", spec.id, tuple(formats))
    result = save(complete=True)
    paths = ", ".join(str(f) for f in written if f is not None)
    say(f"done in {result['seconds']['total']:.0f} s: {paths}")
    return result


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


def _trained_models(
    out: Path,
    spec: Any,
    cert: Any,
    data: Any,
    gate: Any,
    clock: _Clock,
    figures: dict[str, Any],
    say: Callable[[str], None],
    *,
    backbones: Sequence[str],
    variants: Sequence[bool],
    size: str,
    epochs: float,
    trials: int,
    seed: int,
    plant: str,
    progress: bool,
    steps: int,
) -> None:
    """Step 4 of :func:`reproduce`: each model trained, evaluated and run in closed loop."""
    for backbone, cot in _model_runs(backbones, variants):
        name = _model_name(backbone, size, cot)
        say(f"4/{steps}. {name}: train, evaluate, closed loop")
        with clock.step(name):
            model = _train(data, out / "models" / name, say, progress, backbone=backbone,
                           size=size, cot=cot, epochs=epochs, lr=5e-4, seed=seed)  # fmt: skip
            offline = evaluate_model(model, data, gate, out / "models" / name / "eval-test.json")
            _say_offline(say, offline["metrics"])
            options = {"model_path": str(model), "constraint": "off", "device": "cpu"}
            s = closed_loop(
                spec, cert, out / "models" / name / "trials.json", options=options,
                trials=trials, seed=seed, plant=plant,
            )  # fmt: skip
        _say_closed(say, s)
        figures[name] = {"offline": offline["metrics"], "closed_loop": s}


def _model_runs(backbones: Sequence[str], variants: Sequence[bool]) -> list[tuple[str, bool]]:
    """(backbone, CoT) of each model ``reproduce`` trains: Qwen2.5-VL in every variant."""
    return [(b, cot) for b in backbones for cot in (variants if b == "qwen2.5-vl" else (True,))]


def _model_name(backbone: str, size: str, cot: bool) -> str:
    """``qwen25vl-1m-cot``, ``internvl-1m-cot``: the model's folder under ``OUT/models``."""
    return f"{backbone.replace('.', '').replace('-', '')}-{size}-{'cot' if cot else 'nocot'}"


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


def _steps_option(value: str) -> dict[str, int]:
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


def reproduce_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("reproduce"),
    samples: Annotated[int, typer.Option(help="Situations for the training set.")] = 4000,
    epochs: Annotated[float, typer.Option(help="Training passes of each model.")] = 3.0,
    size: Annotated[str, typer.Option(help="1m or 5m.")] = "1m",
    trials: Annotated[int, typer.Option(help="Closed-loop trials of each policy.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of everything.")] = 0,
    threads: Annotated[int, typer.Option(help="torch CPU threads.")] = 1,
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
            help="Backbones to train, comma-separated, or all (Qwen2.5-VL with and without "
            "CoT, the others with CoT: the paper's Table II)."
        ),
    ] = "qwen2.5-vl",
) -> None:
    """Run the paper on this machine: prove, data, training, offline table, closed loop, report.

    Trains Qwen2.5-VL with and without chain-of-thought on a full-observation set (and, with
    --backbones, the other backbones with chain-of-thought), then the
    end-to-end baselines (demonstrations, π0-style and OpenVLA-style training, 100 trials each
    unshielded and shielded), and writes OUT/reproduce.json (wall time of every step, the
    figures) and OUT/report.
    """
    steps = _steps_option(baseline_steps)
    models = _backbones_option(backbones)
    from medvla_policy.train.backbones import SIZES

    if size not in SIZES:
        raise typer.BadParameter(f"--size must be one of {', '.join(SIZES)}, got {size!r}")
    for name, value in (("--threads", threads), ("--episodes", episodes), ("--trials", trials)):
        if value < 1:
            raise typer.BadParameter(f"{name} must be at least 1, got {value}")
    import torch

    torch.set_num_threads(threads)
    reproduce(
        out, samples=samples, epochs=epochs, size=size, trials=trials, seed=seed,
        baselines=baselines, episodes=episodes, baseline_steps=steps,
        baseline_minutes=baseline_minutes, baseline_trials=baseline_trials, threads=threads,
        backbones=models,
    )  # fmt: skip


def register(app: typer.Typer) -> None:
    """Add ``reproduce`` to the ``medvla-safety`` app (a ``medvla_safety.commands`` plugin)."""
    app.command("reproduce")(reproduce_command)
