"""The learned half end to end: the demo's small run and ``medvla-safety reproduce``.

:func:`learned_demo` (a step of ``medvla-safety demo``) generates a small ``datagen`` set,
trains a ~1M-parameter Qwen2.5-VL with chain-of-thought on it, evaluates it offline and runs it
in closed loop through the verified gate, so a newcomer sees a learned policy end to end. It
writes, under ``OUT/learned/``: ``data/`` (the set), ``model/`` (the model folder),
``eval-test.json`` (+ confusion plot) and ``trials.json``. A small set trains a weaker model
than the one in ``docs/learning.md``: the point is the pipeline, and the gate keeps every
mistake from executing.

:func:`reproduce` runs the paper's experiments on this machine: prove, the scripted expert's
100 trials, a full-size set, the models with and without CoT, their offline rows, their
closed-loop runs, and the report (``medvla-safety reproduce --out DIR``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["closed_loop", "evaluate_model", "learned_demo", "make_data", "register", "reproduce"]


def make_data(out: Path, spec: Any, *, samples: int, seed: int, jobs: int = 2) -> Path:
    """A ``datagen`` set (full observation, compact prompt, 64 px views) in ``out``."""
    from medvla_safety.executor import LocalExecutor
    from policy.data.pipeline import DatagenConfig, generate

    config = DatagenConfig(spec=spec.id, samples=samples, out=str(out), seed=seed, image_size=64)
    generate(config, executor=LocalExecutor(jobs), overwrite=True)
    return out


def evaluate_model(model: Path, data: Path, gate: Any, out: Path) -> dict[str, Any]:
    """Evaluate a model folder on the test split (constraint off); write ``out``."""
    from medvla_safety.plugins import create_proposer
    from policy.evaluate import evaluation_report
    from policy.train.run import _load_split

    options = {"model_path": str(model), "constraint": "off", "device": "cpu"}
    return evaluation_report(
        create_proposer("vlm", **options),
        _load_split(data, "test"),
        gate,
        policy={"id": "vlm", "options": options},
        data={"path": str(data), "split": "test"},
        model=model,
        out=out,
    )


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
    """The paper's protocol (``trials`` trials, 6 rounds) through the gate; writes ``out``."""
    from medvla_safety.plugins import create_proposer, plant_factory
    from medvla_safety.trials import default_gate, run_trials

    factory = plant_factory(plant, {})
    opts = dict(options or {})
    report = run_trials(
        spec,
        make_plant=lambda: factory(()),
        make_proposer=lambda: create_proposer(policy, **opts),
        make_gate=default_gate(spec, certificate, None),
        trials=trials,
        max_rounds=6,
        seed=seed,
        policy={"id": policy, "options": opts},
        protocol={"plant": plant, "plant_options": {}, "faults": []},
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
        f"{at3:.0%} at 3; unsafe insertions {s['unsafe_insertions']}; gate rejections "
        f"{rejections}")  # fmt: skip


def _train(data: Path, out: Path, say: Callable[[str], None], **kw: Any) -> Path:
    from policy.train.run import TrainConfig, manifest_summary, train

    result = train(TrainConfig(data=str(data), out=str(out), **kw), overwrite=True, progress=False)
    t = result.manifest["train"]
    say(f"  {manifest_summary(result.manifest)}: {t['steps']} steps in {t['seconds']:.0f} s, "
        f"loss {t['first_loss']:.2f} -> {t['final_loss']:.2f}")  # fmt: skip
    return result.path


def learned_demo(
    out: Path,
    *,
    spec: Any,
    certificate: Any,
    seed: int = 0,
    samples: int = 800,
    epochs: float = 6.0,
    trials: int = 10,
    plant: str = "sim",
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Data, training, offline evaluation and closed loop in one small run.

    Args:
        out: The demo's output folder (``learned/`` is written inside).
        spec: The loaded spec (the one the certificate proves).
        certificate: The proof certificate the gate is built from.
        seed: Seeds the set, the weights and the trials.
        samples: Situations for the set.
        epochs: Training passes.
        trials: Closed-loop trials (6 rounds each).
        plant: ``sim`` or ``fake``.
        say: Where progress lines go.

    Returns:
        The offline metrics and the closed-loop summary.
    """
    from medvla_safety.gate import Gate
    from policy.stack import prepare

    prepare()  # the demo rendered with Mesa before: keep triton out of torch (policy.stack)
    root = out / "learned"
    say(f"generating {samples} samples")
    data = make_data(root / "data", spec, samples=samples, seed=seed)
    say("training a ~1M-parameter Qwen2.5-VL with chain-of-thought")
    model = _train(data, root / "model", say, epochs=epochs, lr=1e-3, seed=seed)
    gate = Gate.from_spec(spec, certificate)
    offline = evaluate_model(model, data, gate, root / "eval-test.json")
    _say_offline(say, offline["metrics"])
    options = {"model_path": str(model), "constraint": "off", "device": "cpu"}
    s = closed_loop(
        spec, certificate, root / "trials.json", options=options, trials=trials, seed=seed,
        plant=plant,
    )  # fmt: skip
    _say_closed(say, s)
    return {"offline": offline["metrics"], "closed_loop": s}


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
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """The paper's experiments on this machine, then the report.

    Args:
        out: The output folder (the report's inputs; the report goes to ``out/report``).
        spec_id: The spec.
        samples: Situations for the set.
        epochs: Training passes of each model.
        size: ``1m`` or ``5m``.
        trials: Closed-loop trials of each policy.
        seed: Seeds everything.
        variants: CoT settings to train (the paper's "Ours Full" and "w/o CoT").
        say: Where progress lines go.

    Returns:
        Wall time of every step and the figures.
    """
    from medvla_safety.gate import Gate
    from medvla_safety.prove import SolverOptions
    from medvla_safety.prove import prove as run_prove
    from medvla_safety.prove.certificate import Certificate
    from medvla_safety.report.cli import report_command
    from medvla_safety.spec import load_spec
    from policy.stack import prepare

    t0 = time.perf_counter()
    times: dict[str, float] = {}
    figures: dict[str, Any] = {}
    out.mkdir(parents=True, exist_ok=True)
    spec = load_spec(spec_id)
    say(f"1. prove {spec.id}")
    proof = run_prove(spec, SolverOptions(seed=seed))
    (out / "proof.json").write_text(json.dumps(proof.to_json(), indent=2) + "\n")
    if proof.exit_code != 0:
        raise typer.Exit(proof.exit_code)
    cert = Certificate.from_report(proof)
    cert.write(out / "certificate.json")
    times["prove"] = time.perf_counter() - t0
    say(f"2. the scripted expert, {trials} trials")
    figures["scripted"] = closed_loop(
        spec, cert, out / "trials.json", policy="scripted", trials=trials, seed=seed
    )
    _say_closed(say, figures["scripted"])
    times["scripted"] = time.perf_counter() - t0 - sum(times.values())
    prepare()  # the trials rendered with Mesa: keep triton out of torch (policy.stack)
    say(f"3. datagen, {samples} samples")
    data = make_data(out / "data", spec, samples=samples, seed=seed)
    times["datagen"] = time.perf_counter() - t0 - sum(times.values())
    gate = Gate.from_spec(spec, cert)
    for cot in variants:
        name = f"qwen25vl-{size}-{'cot' if cot else 'nocot'}"
        say(f"4. {name}: train, evaluate, closed loop")
        model = _train(data, out / "models" / name, say, size=size, cot=cot, epochs=epochs,
                       lr=5e-4, seed=seed)  # fmt: skip
        offline = evaluate_model(model, data, gate, out / "models" / name / "eval-test.json")
        _say_offline(say, offline["metrics"])
        options = {"model_path": str(model), "constraint": "off", "device": "cpu"}
        s = closed_loop(
            spec, cert, out / "models" / name / "trials.json", options=options, trials=trials,
            seed=seed,
        )  # fmt: skip
        _say_closed(say, s)
        figures[name] = {"offline": offline["metrics"], "closed_loop": s}
        times[name] = time.perf_counter() - t0 - sum(times.values())
    say("5. the report")
    html, pdf = report_command(out, out / "report", spec.id, ("html", "pdf"))
    times["report"] = time.perf_counter() - t0 - sum(times.values())
    result = {"seconds": {**times, "total": time.perf_counter() - t0}, "figures": figures}
    (out / "reproduce.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    say(f"done in {result['seconds']['total']:.0f} s: {html}, {pdf}")
    return result


def reproduce_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("reproduce"),
    samples: Annotated[int, typer.Option(help="Situations for the training set.")] = 4000,
    epochs: Annotated[float, typer.Option(help="Training passes of each model.")] = 3.0,
    size: Annotated[str, typer.Option(help="1m or 5m.")] = "1m",
    trials: Annotated[int, typer.Option(help="Closed-loop trials of each policy.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of everything.")] = 0,
    threads: Annotated[int, typer.Option(help="torch CPU threads.")] = 1,
) -> None:
    """Run the paper on this machine: prove, data, training, offline table, closed loop, report.

    Trains Qwen2.5-VL with and without chain-of-thought on a full-observation set and writes
    OUT/reproduce.json (wall time of every step, the figures) and OUT/report.
    """
    import torch

    torch.set_num_threads(max(1, threads))
    reproduce(out, samples=samples, epochs=epochs, size=size, trials=trials, seed=seed)


def register(app: typer.Typer) -> None:
    """Add ``reproduce`` to the ``medvla-safety`` app (a ``medvla_safety.commands`` plugin)."""
    app.command("reproduce")(reproduce_command)
