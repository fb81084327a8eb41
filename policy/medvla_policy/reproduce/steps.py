"""The steps ``reproduce`` and ``demo``'s learned step share: data, training, evaluation, trials.

:func:`make_data` (a ``datagen`` set), :func:`train_model` (``train``), :func:`evaluate_model`
(the offline row on the test split) and :func:`closed_loop` (the trials protocol through the
gate), with the clock that times each step of a run and its progress lines.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "Clock",
    "closed_loop",
    "evaluate_model",
    "figures_of",
    "make_data",
    "say_closed",
    "say_offline",
    "train_model",
]


class Clock:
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
    out: Path,
    spec: Any,
    *,
    samples: int,
    seed: int,
    jobs: int = 2,
    progress: bool = False,
    observation: str = "full",
    image_size: int = 64,
) -> Path:
    """A ``datagen`` set (compact prompt) in ``out``.

    ``observation="full"`` (the default, the demo's set): the full observation at
    ``image_size`` (64) px. ``observation="vision"``: the recipe of docs/learning.md's best row,
    ``datagen --observation vision --vision-readout --roi --camera-faults`` (give
    ``image_size=128``). ``progress`` shows a bar per stage, as ``medvla-safety datagen`` does.
    """
    from medvla_policy.data.pipeline import DatagenConfig, generate
    from medvla_safety.analysis.executor import LocalExecutor
    from medvla_safety.outputs.cli.app import progress_bar

    vision = observation == "vision"
    config = DatagenConfig(
        spec=spec.id, samples=samples, out=str(out), seed=seed, image_size=image_size,
        observation=observation, vision_readout=vision, roi=vision, camera_faults=vision,
    )  # fmt: skip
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


def say_offline(say: Callable[[str], None], m: dict[str, Any]) -> None:
    """Say an evaluation's ``metrics`` in one line."""
    rejected, unsafe = m["gate_rejection_rate"], m["unsafe_proposals"]
    say(f"  offline: EM {m['exact_match']:.1%}, macro-F1 {m['macro_f1']:.3f}, gate would "
        f"reject {rejected:.1%}, unsafe INSERT proposals {unsafe}")  # fmt: skip


def say_closed(say: Callable[[str], None], s: dict[str, Any]) -> None:
    """Say a closed-loop run's ``summary`` in one line."""
    at3, rejections = s["success_by_budget"].get("3", 0.0), sum(s["rejections_by_reason"].values())
    say(f"  closed loop, {s['trials']} trials: success {s['success_rate']:.0%} at 6 rounds, "
        f"{at3:.0%} at 3; unsafe insertions {s['unsafe_goal']}; gate rejections "
        f"{rejections}")  # fmt: skip


def figures_of(
    model: Path,
    data: Path,
    gate: Any,
    folder: Path,
    say: Callable[[str], None],
    *,
    spec: Any,
    cert: Any,
    trials: int,
    seed: int,
    plant: str,
) -> dict[str, Any]:
    """Evaluate ``model`` on the test split and run its trials, in ``folder``: its figures.

    Writes ``folder/eval-test.json`` and ``folder/trials.json`` and says both in a line.
    """
    offline = evaluate_model(model, data, gate, folder / "eval-test.json")
    say_offline(say, offline["metrics"])
    options = {"model_path": str(model), "constraint": "off", "device": "cpu"}
    s = closed_loop(
        spec, cert, folder / "trials.json", options=options, trials=trials, seed=seed, plant=plant
    )
    say_closed(say, s)
    return {"offline": offline["metrics"], "closed_loop": s}


def train_model(
    data: Path, out: Path, say: Callable[[str], None], progress: bool = False, **kw: Any
) -> Path:
    """Train a model folder ``out`` on the set ``data`` (``kw``: :class:`TrainConfig` fields).

    Overwrites ``out``; says the model, its steps, seconds and loss in one line.
    """
    from medvla_policy.train.run import TrainConfig, train

    config = TrainConfig(data=str(data), out=str(out), **kw)
    result = train(config, overwrite=True, progress=progress)
    t = result.manifest.train
    say(f"  {result.manifest.summary()}: {t.steps} steps in {t.seconds:.0f} s, "
        f"loss {t.first_loss or 0.0:.2f} -> {t.final_loss or 0.0:.2f}")  # fmt: skip
    return result.path
