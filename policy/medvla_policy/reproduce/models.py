"""``reproduce``'s trained models: the vision-mode headline, one per training seed, and the oracle.

The headline (:func:`vision_models`) is docs/learning.md's best row: on a vision-mode set with
the ROI images (``datagen --observation vision --vision-readout --roi --camera-faults
--image-size 128``), a ``1m`` Qwen2.5-VL with the learned ROI reader (``train --roi-reader
--image-px 112 --epochs 4 --batch-size 8 --lr 1e-3``), with and without CoT, for each training
seed; each evaluated on the test split and run in closed loop on the ``sim-roi`` plant (the
plant whose frames carry the ROI readout the model needs). :func:`seed_summary` gives the mean
and the minimum across seeds. The oracle (:func:`oracle_models`) is the ``full`` observation,
whose prompt holds the measured state: a state oracle, kept as an ablation.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from medvla_policy.reproduce.steps import Clock, figures_of, train_model

__all__ = [
    "SUMMARY_FIGURES",
    "VisionRecipe",
    "model_name",
    "oracle_models",
    "seed_summary",
    "vision_models",
    "worst_function",
]

#: The figures :func:`seed_summary` summarises across seeds, each a function of one model's
#: entry (``offline``: the evaluation's ``metrics``; ``closed_loop``: the trials' ``summary``).
SUMMARY_FIGURES: Mapping[str, Callable[[Mapping[str, Any]], float | None]] = {
    "exact_match": lambda m: float(m["offline"]["exact_match"]),
    "macro_f1": lambda m: float(m["offline"]["macro_f1"]),
    "worst_function_accuracy": lambda m: worst_function(m["offline"])[1],
    "closed_loop_success": lambda m: float(m["closed_loop"]["success_rate"]),
}


@dataclass(frozen=True)
class VisionRecipe:
    """How each vision-mode model is trained (docs/learning.md's best row by default).

    Attributes:
        size: ``1m`` or ``5m``.
        epochs: The VLM's passes over the training split.
        batch_size: Rows per step.
        lr: Peak learning rate.
        image_px: Side of each view after resizing.
        reader_epochs: The ROI reader's passes over the readable training rows.
    """

    size: str = "1m"
    epochs: float = 4.0
    batch_size: int = 8
    lr: float = 1e-3
    image_px: int = 112
    reader_epochs: int = 15


def model_name(backbone: str, size: str, cot: bool) -> str:
    """``qwen25vl-1m-cot``, ``internvl-1m-cot``: a model's folder name."""
    return f"{backbone.replace('.', '').replace('-', '')}-{size}-{'cot' if cot else 'nocot'}"


def worst_function(metrics: Mapping[str, Any]) -> tuple[str | None, float | None]:
    """The function with the lowest accuracy among those the split has rows of, and its accuracy.

    ``(None, None)`` when no function has a row (an empty split).

    Example:
        >>> worst_function({"per_function": {"A": {"support": 3, "accuracy": 0.5},
        ...     "B": {"support": 0, "accuracy": 0.0}, "C": {"support": 2, "accuracy": 1.0}}})
        ('A', 0.5)
    """
    scored = [(float(s["accuracy"]), f) for f, s in metrics["per_function"].items() if s["support"]]
    if not scored:
        return None, None
    accuracy, function = min(scored)
    return function, accuracy


def seed_summary(models: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Per variant (``cot``, ``nocot``): each figure's values across seeds, mean and minimum.

    Args:
        models: The models' entries (``seed``, ``cot``, ``offline``, ``closed_loop``), as
            :func:`vision_models` returns them under ``models``.

    Returns:
        Per variant present: ``seeds`` (in the models' order) and, for each of
        :data:`SUMMARY_FIGURES`, ``{"values", "mean", "min"}`` (``mean`` and ``min`` None
        when a seed has no value), and ``worst_functions`` (each seed's worst function). With
        an F(s)-removed model (``shows_allowed`` False; not among the variants' seeds):
        ``fs_ablation``, its ``seed``, ``exact_match``, the same seed's CoT model's
        (``exact_match_with_fs``) and the difference (``effect``).
    """
    summary: dict[str, Any] = {}
    for variant, cot in (("cot", True), ("nocot", False)):
        runs = [m for m in models.values() if m["cot"] is cot and m.get("shows_allowed", True)]
        if not runs:
            continue
        entry: dict[str, Any] = {"seeds": [m["seed"] for m in runs]}
        for figure, read in SUMMARY_FIGURES.items():
            values = [read(m) for m in runs]
            known = [v for v in values if v is not None]
            whole = len(known) == len(values)
            entry[figure] = {
                "values": values,
                "mean": statistics.fmean(known) if whole else None,
                "min": min(known) if whole else None,
            }
        entry["worst_functions"] = [worst_function(m["offline"])[0] for m in runs]
        summary[variant] = entry
    ablated = [m for m in models.values() if m.get("shows_allowed", True) is False]
    if ablated:
        m = ablated[0]
        same = [
            o for o in models.values()
            if o["seed"] == m["seed"] and o["cot"] is m["cot"] and o.get("shows_allowed", True)
        ]  # fmt: skip
        em = float(m["offline"]["exact_match"])
        with_fs = float(same[0]["offline"]["exact_match"]) if same else None
        summary["fs_ablation"] = {
            "seed": m["seed"],
            "exact_match": em,
            "exact_match_with_fs": with_fs,
            "effect": None if with_fs is None else em - with_fs,
        }
    return summary


def _say_summary(say: Callable[[str], None], summary: Mapping[str, Any]) -> None:
    def pct(x: float | None) -> str:
        return "—" if x is None else f"{x:.1%}"

    for variant, s in summary.items():
        if variant == "fs_ablation":
            effect = s["effect"]
            say(f"  seed {s['seed']}, cot without F(s): EM {pct(s['exact_match'])} (with F(s) "
                f"{pct(s['exact_match_with_fs'])}, effect "
                f"{'—' if effect is None else f'{100 * effect:+.1f} points'})")  # fmt: skip
            continue
        em, f1 = s["exact_match"], s["macro_f1"]
        worst, closed = s["worst_function_accuracy"], s["closed_loop_success"]
        say(f"  seeds {', '.join(map(str, s['seeds']))}, {variant}: EM mean {pct(em['mean'])} "
            f"(min {pct(em['min'])}), macro-F1 mean {f1['mean']:.3f} (min {f1['min']:.3f}), "
            f"worst function mean {pct(worst['mean'])} (min {pct(worst['min'])}), closed loop "
            f"mean {pct(closed['mean'])} (min {pct(closed['min'])})")  # fmt: skip


def _run_model(
    spec: Any,
    cert: Any,
    data: Path,
    gate: Any,
    folder: Path,
    say: Callable[[str], None],
    *,
    trials: int,
    trial_seed: int,
    plant: str,
    progress: bool,
    **train: Any,
) -> dict[str, Any]:
    """Train ``folder``, evaluate it on the test split, run its trials: its figures."""
    model = train_model(data, folder, say, progress, **train)
    return figures_of(
        model, data, gate, folder, say, spec=spec, cert=cert, trials=trials, seed=trial_seed,
        plant=plant,
    )  # fmt: skip


def vision_models(
    out: Path,
    spec: Any,
    cert: Any,
    data: Path,
    gate: Any,
    *,
    seeds: Sequence[int],
    variants: Sequence[bool] = (True, False),
    fs_ablation: bool = True,
    recipe: VisionRecipe = VisionRecipe(),
    trials: int = 100,
    trial_seed: int = 0,
    clock: Clock | None = None,
    progress: bool = True,
    say: Callable[[str], None] = print,
    label: str = "4",
    into: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The headline rows: per training seed, Qwen2.5-VL with the ROI reader, CoT and not.

    With ``fs_ablation``, the first seed also trains its CoT model on prompts without F(s)
    (``seedS/NAME-nofs``, its reader the seed's; the entry has ``shows_allowed`` False).

    Each seed trains its own ROI reader (with that seed) and its own VLMs: the seeds' spread
    is the whole proposer's, the reader's included. Within a seed the second variant reuses
    the first's reader (``train --roi-reader-from``), so the CoT gap is measured on one reader.
    Each model is evaluated on ``data``'s test split and run ``trials`` times (6 rounds,
    constraint off, the trials' seeds from ``trial_seed``, the same for every training seed)
    on the ``sim-roi`` plant. Writes ``out/models/vision/seedS/NAME/`` (the model,
    ``eval-test.json``, ``trials.json``).

    Args:
        out: The run's folder.
        spec: The loaded spec.
        cert: The proof certificate the gate is built from.
        data: A vision-mode set with the ROI images.
        gate: The gate the offline replies are judged with.
        seeds: The training seeds.
        variants: CoT settings, in order (the first trains the seed's reader).
        fs_ablation: Also train, for the first seed, the CoT model without F(s) in the
            prompt (``train --no-fs``, the seed's reader), into ``seedS/NAME-nofs``.
        recipe: The training settings.
        trials: Closed-loop trials of each model.
        trial_seed: The first trial's seed.
        clock: Times each model as step ``vision-seedS-NAME``.
        progress: Progress bars on training and trials.
        say: Where progress lines go.
        label: The step's number in the run's progress lines.
        into: Filled as the models finish (each model's entry as soon as it has run), so a
            run stopped part way keeps the seeds it ran; None: a new dict.

    Returns:
        ``into``: ``seeds``, ``models`` (per ``seedS/NAME``: ``seed``, ``cot``, ``path``,
        ``offline``, ``closed_loop``) and, once every model has run, ``summary``
        (:func:`seed_summary`).
    """
    clock = clock or Clock()
    result = {} if into is None else into
    models: dict[str, Any] = {}
    result.update(seeds=list(seeds), models=models)
    for seed in seeds:
        reader_from: str | None = None
        ablate = fs_ablation and seed == seeds[0] and True in variants
        for cot, fs in [*((c, True) for c in variants), *([(True, False)] if ablate else [])]:
            name = model_name("qwen2.5-vl", recipe.size, cot) + ("" if fs else "-nofs")
            folder = out / "models" / "vision" / f"seed{seed}" / name
            reader = "its reader" if reader_from is None else "the seed's reader"
            say(f"{label}. vision, training seed {seed}, {name} with {reader}: train, "
                "evaluate, closed loop on sim-roi")  # fmt: skip
            with clock.step(f"vision-seed{seed}-{name}"):
                figures = _run_model(
                    spec, cert, data, gate, folder, say, trials=trials, trial_seed=trial_seed,
                    plant="sim-roi", progress=progress, backbone="qwen2.5-vl", size=recipe.size,
                    cot=cot, epochs=recipe.epochs, batch_size=recipe.batch_size, lr=recipe.lr,
                    image_px=recipe.image_px, seed=seed, roi_reader=True,
                    roi_reader_epochs=recipe.reader_epochs, roi_reader_from=reader_from,
                    show_allowed=fs,
                )  # fmt: skip
                path = folder.relative_to(out).as_posix()  # in the step: saved at its end
                models[f"seed{seed}/{name}"] = {
                    "seed": seed, "cot": cot, "path": path, **({} if fs else {"shows_allowed": fs}),
                    **figures,
                }  # fmt: skip
            reader_from = reader_from or str(folder)
    result["summary"] = seed_summary(models)
    _say_summary(say, result["summary"])
    return result


def oracle_models(
    out: Path,
    spec: Any,
    cert: Any,
    data: Path,
    gate: Any,
    *,
    backbones: Sequence[str] = ("qwen2.5-vl",),
    size: str = "1m",
    epochs: float = 4.0,
    trials: int = 100,
    seed: int = 0,
    plant: str = "sim",
    clock: Clock | None = None,
    progress: bool = True,
    say: Callable[[str], None] = print,
    label: str = "5",
) -> dict[str, Any]:
    """The state-oracle ablation: each backbone with CoT on the ``full`` observation.

    The ``full`` prompt holds the measured state (exposure, focus, the needle's offset), so
    the decision is a lookup: these rows bound what reading adds, they are not the headline.
    Trained with ``--lr 5e-4`` (the earlier ``reproduce``'s recipe), evaluated on ``data``'s
    test split and run ``trials`` times on ``plant``; writes ``out/models/oracle/NAME/``.

    Returns:
        ``observation`` (``full``), ``note`` and ``models`` (per NAME: ``backbone``, ``path``,
        ``offline``, ``closed_loop``).
    """
    clock = clock or Clock()
    models: dict[str, Any] = {}
    for backbone in backbones:
        name = model_name(backbone, size, True)
        folder = out / "models" / "oracle" / name
        say(f"{label}. state oracle (full observation), {name}: train, evaluate, closed loop")
        with clock.step(f"oracle-{name}"):
            figures = _run_model(
                spec, cert, data, gate, folder, say, trials=trials, trial_seed=seed,
                plant=plant, progress=progress, backbone=backbone, size=size, cot=True,
                epochs=epochs, lr=5e-4, seed=seed,
            )  # fmt: skip
        path = folder.relative_to(out).as_posix()
        models[name] = {"backbone": backbone, "path": path, **figures}
    note = "full observation: the prompt holds the measured state (a state oracle, an ablation)"
    return {"observation": "full", "note": note, "models": models}
